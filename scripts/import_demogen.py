"""Import DemoGen-release demos.

``python scripts/import_demogen.py --source X.zarr --masks DIR --objects A B --parsing-frames 0 6 68 83 --out Y.zarr``
"""

import sys

if __name__ == "__main__":
    import _startup  # first: a Ctrl-C during the imports below is one line too

    _startup.guard()
    from demogen_gym.cli.args import run_script

    sys.exit(run_script("import_demogen"))
