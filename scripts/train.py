"""Train DP3 on demonstration datasets.

``python scripts/train.py --dataset PATH [--dataset PATH2] --config cpu --obs-action-pairs 200000 --seed 0 \\
--out runs/NAME``
"""

import sys

if __name__ == "__main__":
    import _startup  # first: a Ctrl-C during the imports below is one line too

    _startup.guard()
    from demogen_gym.cli.args import run_script

    sys.exit(run_script("train"))
