# The rendered camera of `iocs run SCENARIO --camera`: the simulator's true poses are drawn as
# markers on a top-view image, the vision node finds them again and publishes /agent_<i>/pose.
# Keys: src/iocs_vision/iocs_vision/config.py.
detector: orb            # orb (the paper's method) or aruco
marker_size_px: 0        # 0: the robot's body diameter (robot.body_radius; 30 px for an e-puck at 2.5 mm/px)
source: topic            # frames from the rendered camera on /camera/image_raw
calibration_file: ''     # '': the scenario's ideal top-view camera (metres_per_pixel)
view_margin: 0.15        # m of floor seen beyond each arena edge (robots of the paper's law leave the table);
                         # 760x600 px: frames over ~500 kB leave Fast DDS shared memory (p95 latency 3.5 -> 16 ms)
render:
  noise: 4.0             # Gaussian noise sigma [grey levels]
  blur: 0                # horizontal motion blur kernel [px], 0 = none
  gradient: 30.0         # lighting change across the frame [grey levels]
