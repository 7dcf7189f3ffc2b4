"""Picture of a demo: ``python scripts/visualize.py --dataset data/source/pick_cube.zarr --out demo.png``."""

import sys

from demogen_gym.visualize import main

if __name__ == "__main__":
    sys.exit(main())
