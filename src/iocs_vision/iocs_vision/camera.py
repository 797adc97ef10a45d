"""``python -m iocs_vision.camera``: the rendered camera of the simulation loop (see node.py)."""

import sys

from iocs_vision.node import camera_main

if __name__ == '__main__':
    sys.exit(camera_main())
