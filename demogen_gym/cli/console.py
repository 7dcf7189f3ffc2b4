"""The ``demogen-*`` console scripts: the same entry as ``scripts/<name>.py``.

Each runs :func:`demogen_gym.cli.args.run_script`, so an installed command has the input/output
check, the existing-output rule and the one-line Ctrl-C of the scripts (the module ``main``
functions alone do not). The package's own import comes first here (the console script's
loader imports it to find this module), so a Ctrl-C in that second is Python's traceback.
"""

from __future__ import annotations

import sys

__all__ = [
    "collect",
    "evaluate",
    "export",
    "generate",
    "identify_arm",
    "import_demogen",
    "train",
    "validate",
    "visualize",
]


def _run(name: str) -> None:
    from demogen_gym.cli.args import run_script

    sys.exit(run_script(name))


def collect() -> None:
    """``demogen-collect``: ``scripts/collect.py``."""
    _run("collect")


def generate() -> None:
    """``demogen-generate``: ``scripts/generate.py``."""
    _run("generate")


def validate() -> None:
    """``demogen-validate``: ``scripts/validate.py``."""
    _run("validate")


def visualize() -> None:
    """``demogen-visualize``: ``scripts/visualize.py``."""
    _run("visualize")


def train() -> None:
    """``demogen-train``: ``scripts/train.py``."""
    _run("train")


def evaluate() -> None:
    """``demogen-evaluate``: ``scripts/evaluate.py``."""
    _run("evaluate")


def identify_arm() -> None:
    """``demogen-identify-arm``: ``scripts/identify_arm.py``."""
    _run("identify_arm")


def import_demogen() -> None:
    """``demogen-import``: ``scripts/import_demogen.py``."""
    _run("import_demogen")


def export() -> None:
    """``demogen-export``: ``scripts/export.py``."""
    _run("export")
