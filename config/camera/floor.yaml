# Floor calibration of the webcam: where four (or more) floor points appear in the image.
# Measure them once the camera is fixed: put a marker (or a coin) on each arena corner, read its
# pixel in a frame (e.g. with `python -m iocs_vision.node` logs or any image viewer).
# world: metres in the arena frame (x right, y away from you, REP 103); pixels: (u right, v down).
pixels: [[40, 440], [600, 440], [600, 40], [40, 40]]
world:  [[0.0, 0.0], [1.6, 0.0], [1.6, 1.2], [0.0, 1.2]]
camera_height: 1.5        # m above the floor (for the marker-height correction)
camera_foot: [0.8, 0.6]   # the floor point under the camera [m]
marker_height: 0.055      # marker on top of the e-puck [m]
