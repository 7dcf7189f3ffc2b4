"""Fit an arm model from a calibration run: ``python scripts/identify_arm.py --source SOURCE.zarr --out arm.json``."""

import sys

from demogen_gym.arm_calibration import main

if __name__ == "__main__":
    sys.exit(main())
