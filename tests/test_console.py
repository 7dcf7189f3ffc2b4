"""The ``demogen-*`` console scripts run the commands as ``scripts/<name>.py`` do (the I/O check, Ctrl-C)."""

import importlib
import inspect
import subprocess
import sys
import tomllib
from pathlib import Path

from demogen_gym.cli.args import COMMANDS, USAGE_ERROR

ROOT = Path(__file__).resolve().parents[1]


def test_every_console_script_is_a_command_of_the_scripts():
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert len(scripts) == len(COMMANDS)
    for name, target in scripts.items():
        module, function = target.split(":")
        assert module == "demogen_gym.cli.console", name
        source = inspect.getsource(getattr(importlib.import_module(module), function))
        command = source.split('_run("')[1].split('"')[0]
        assert command in COMMANDS and (ROOT / "scripts" / f"{command}.py").is_file(), name


def test_an_installed_command_refuses_to_overwrite_its_input_in_one_line(tmp_path):
    dataset = tmp_path / "d.zarr"
    dataset.mkdir()
    code = "import sys; sys.argv[1:] = sys.argv[2:]; from demogen_gym.cli.console import validate; validate()"
    proc = subprocess.run(
        [sys.executable, "-c", code, "-", "--dataset", str(dataset), "--report", str(dataset)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == USAGE_ERROR and "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines() == [
        f"error: --report {dataset}: would overwrite the input --dataset {dataset} (the same path); "
        "not allowed, even with --overwrite"
    ]
