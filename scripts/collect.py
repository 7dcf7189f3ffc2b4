"""Record source demonstrations: ``python scripts/collect.py --env DemoGen/PickCube-v0 --out ...``."""

import sys

from demogen_gym.collect import main

if __name__ == "__main__":
    sys.exit(main())
