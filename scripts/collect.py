"""Record source demonstrations: ``python scripts/collect.py --env DemoGen/PickCube-v0 --out ...``."""

import sys

if __name__ == "__main__":
    import _startup  # first: a Ctrl-C during the imports below is one line too

    _startup.guard()
    from demogen_gym.cli.args import run_script

    sys.exit(run_script("collect"))
