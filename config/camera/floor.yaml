# Floor calibration of the webcam: where four (or more) floor points appear in the image.
# Measure them once the camera is fixed: lay the markers of agents 0-3 on the arena's corners and run
#   iocs-calibrate --source 0 --point 0=0,0 --point 1=1.6,0 --point 2=1.6,1.2 --point 3=0,1.2 --output floor.yaml
# (or read the pixels of four known floor points in any image viewer). These values are an example.
# world: metres in the arena frame (x right, y away from you, REP 103); pixels: (u right, v down).
pixels: [[40, 440], [600, 440], [600, 40], [40, 40]]
world:  [[0.0, 0.0], [1.6, 0.0], [1.6, 1.2], [0.0, 1.2]]
camera_height: 1.5        # m above the floor (for the marker-height correction)
camera_foot: [0.8, 0.6]   # the floor point under the camera [m]
marker_height: 0.055      # marker on top of the e-puck [m]
