"""Validate generated demos in simulation: ``python scripts/validate.py --dataset OUT.zarr --report r.json``."""

import sys

from demogen_gym.validation import main

if __name__ == "__main__":
    sys.exit(main())
