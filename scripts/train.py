"""Train DP3 on demonstration datasets.

``python scripts/train.py --dataset PATH [--dataset PATH2] --config cpu --obs-action-pairs 200000 --seed 0 \\
--out runs/NAME``
"""

import sys

from demogen_gym.training import main

if __name__ == "__main__":
    sys.exit(main())
