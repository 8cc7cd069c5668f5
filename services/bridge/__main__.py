"""``python -m services.bridge``: the robot-side service (serial link to the Nano and the camera)."""

import sys

from services.bridge.node import main

if __name__ == "__main__":
    sys.exit(main())
