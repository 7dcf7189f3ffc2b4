"""Generate demos: ``python scripts/generate.py --source SRC.zarr --n 100 --out OUT.zarr``."""

import sys

from demogen_gym.generation.cli import main

if __name__ == "__main__":
    sys.exit(main())
