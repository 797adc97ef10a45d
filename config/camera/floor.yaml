# Floor calibration of the webcam: where five (or more) floor points appear in the image.
# Measure them once the camera is fixed: lay the markers of agents 0-4 on known floor points (the
# arena's corners and its centre) and run
#   iocs-calibrate --source 0 --lens lens.yaml --point 0=0,0 --point 1=1.6,0 --point 2=1.6,1.2 \
#       --point 3=0,1.2 --point 4=0.8,0.6 --output floor.yaml
# (it prints the leave-one-out error: each point predicted from the others; four points always fit
# exactly and tell nothing). These values are an example. Keys: calibration.CALIBRATION_KEYS.
# world: metres in the arena frame (x right, y away from you, REP 103);
# pixels: (u right, v down) as the camera delivers them (distorted, if the lens distorts).
pixels: [[40, 440], [600, 440], [600, 40], [40, 40], [320, 240]]
world:  [[0.0, 0.0], [1.6, 0.0], [1.6, 1.2], [0.0, 1.2], [0.8, 0.6]]
camera_height: 1.5        # m above the floor (for the marker-height correction)
camera_foot: [0.8, 0.6]   # the floor point under the camera [m]
marker_height: 0.055      # marker on top of the e-puck [m]
# The lens (optional; iocs-calibrate --chessboard writes them, --lens copies them here). Pixels are
# undistorted with them before the homography; frames of another size than image_size are refused.
#   camera_matrix: [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]   # px
#   distortion: [k1, k2, p1, p2, k3]                        # OpenCV's model
#   image_size: [640, 480]                                  # px
