"""Fit an arm model from a calibration run: ``python scripts/identify_arm.py --source SOURCE.zarr --out arm.json``."""

import sys

if __name__ == "__main__":
    import _startup  # first: a Ctrl-C during the imports below is one line too

    _startup.guard()
    from demogen_gym.cli.args import run_script

    sys.exit(run_script("identify_arm"))
