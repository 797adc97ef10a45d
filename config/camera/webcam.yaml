# The top-view webcam of `iocs run SCENARIO --hardware epuck` (see README, "Running on e-pucks").
# Keys: src/iocs_vision/iocs_vision/config.py.
detector: orb            # orb (the paper's method) or aruco (print tags with iocs-markers --kind aruco)
marker_size_px: 0        # 0: the e-puck's 74 mm body as the calibration sees it; or the printed marker's side in px
source: '0'              # camera index (/dev/video0), a video file or a URL for cv2.VideoCapture
calibration_file: floor.yaml   # floor homography from >= 4 surveyed points (relative to this file)
