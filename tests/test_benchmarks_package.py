"""benchmarks/ is a package: each script runs as a file and as a module, with one _results; so do the studies."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("script", ["env_speed", "validation_figures", "reliability"])
@pytest.mark.parametrize("mode", ["file", "module"])
def test_a_script_runs_both_ways(script: str, mode: str) -> None:
    args = [f"benchmarks/{script}.py"] if mode == "file" else ["-m", f"benchmarks.{script}"]
    proc = _run(*args, "--help")
    assert proc.returncode == 0, proc.stderr
    assert "usage:" in proc.stdout


def test_the_scripts_share_one_results_module() -> None:
    # Run as a file, validation_figures imports benchmarks._results, not a second copy named _results.
    code = (
        "import runpy, sys; sys.argv = ['validation_figures.py', '--help']\n"
        "try:\n"
        "    runpy.run_path('benchmarks/validation_figures.py', run_name='__main__')\n"
        "except SystemExit:\n"
        "    pass\n"
        "print('benchmarks._results' in sys.modules, '_results' in sys.modules)\n"
    )
    proc = _run("-c", code)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == "True False"


def test_sim_table_dry_run_as_a_module() -> None:
    proc = _run("-m", "benchmarks.sim_table", "--dry-run", "--quick")
    assert proc.returncode == 0, proc.stderr
    assert "cells:" in proc.stdout


def test_run_all_reruns_every_benchmark_script() -> None:
    # benchmarks/ keeps only the measurements that are rerun; a one-off study belongs in studies/.
    from benchmarks import run_all

    scripts = {p.stem for p in (ROOT / "benchmarks").glob("*.py")} - {"__init__", "_results", "run_all"}
    assert {s.script for s in run_all.STEPS} == scripts
    proc = _run("benchmarks/run_all.py", "--list", "--policies", "--sim-table")
    assert proc.returncode == 0, proc.stderr
    assert "benchmarks/sim_table.py --quick --report-only" in proc.stdout


STUDIES = sorted(p.relative_to(ROOT) for p in (ROOT / "studies").glob("*/*.py") if p.name != "__init__.py")


@pytest.mark.parametrize("script", STUDIES, ids=lambda p: p.stem)
def test_a_study_runs_from_its_folder(script: Path) -> None:
    proc = _run(str(script), "--help")
    assert proc.returncode == 0, proc.stderr
    assert "usage:" in proc.stdout


def test_a_study_runs_as_a_module() -> None:
    proc = _run("-m", "studies.gap_by_distance.gap_by_distance", "--help")
    assert proc.returncode == 0, proc.stderr
    assert "usage:" in proc.stdout
