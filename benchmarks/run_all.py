"""Rerun the benchmarks: each step rewrites its sections of its page and their entries in RESULTS.md.

Usage:
    python benchmarks/run_all.py                 # the measurements (hours on 2 cores)
    python benchmarks/run_all.py --policies      # also the extensions' DP3 checks (each trains DP3)
    python benchmarks/run_all.py --sim-table     # also the headline DP3 table (days on 2 cores)
    python benchmarks/run_all.py --list          # the steps, run nothing
    python benchmarks/run_all.py --only env_speed expert_success

Each step is the command recorded in its section (its ``Reproduce:`` line); the robosuite steps
run only where robosuite is installed, the Ray ones where Ray is. The steps that train DP3 read
the datasets of an earlier step (``--workdir``, a fresh temporary folder by default), so they run
after it. The one-off studies in ``studies/`` are not rerun here.
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROBOSUITE = ("DemoGen/RobosuiteLift-v0", "DemoGen/RobosuiteStack-v0", "DemoGen/RobosuiteNutAssembly-v0")
WORK = "{work}"  # replaced by --workdir in a step's arguments


@dataclass(frozen=True)
class Step:
    """One benchmark command: ``benchmarks/<script>.py`` with ``args``."""

    script: str
    args: tuple[str, ...] = ()
    needs: tuple[str, ...] = ()  # modules that must be installed (robosuite, ray)
    kind: str = "measurement"  # "measurement", "policy" (trains DP3) or "sim-table"

    def command(self, work: Path) -> list[str]:
        """The command line, the work folder filled in."""
        args = [a.replace(WORK, str(work)) for a in self.args]
        return [sys.executable, str(HERE / f"{self.script}.py"), *args]


STEPS = (
    Step("env_speed"),
    Step("expert_success"),
    Step("synthesis_speed"),
    Step("synthesis_speed", ("--end-to-end", "--n", "64")),
    Step("validation_figures"),
    Step("reliability", ("--every", "1", "--trials", "20", "--loads", "200")),
    Step("reliability", ("--fuzz", "--fuzz-seed", "0")),
    Step("parallel_evaluation", ("--episodes", "100"), needs=("ray",)),
    Step("parallel_validation", ("--n", "100"), needs=("ray",)),
    Step("env_speed", ("--env", *ROBOSUITE, "--repeats", "3", "--section", "Env speed (robosuite)"), ("robosuite",)),
    Step("expert_success", ("--env", *ROBOSUITE, "--section", "Expert success (robosuite)"), ("robosuite",)),
    # validation_figures names its robosuite section itself (by backend).
    Step("validation_figures", ("--env", *ROBOSUITE), ("robosuite",)),
    Step(
        "tracking_models",
        ("--env", "DemoGen/PickCube-v0", "DemoGen/StackCube-v0", "DemoGen/Assembly-v0", "DemoGen/RobosuiteLift-v0")
        + ("--n", "10"),
        ("robosuite",),
    ),
    Step("arm_twin_mismatch", ("--env", "DemoGen/PickCube-v0", "DemoGen/StackCube-v0", "--n", "10")),
    Step("robot_model_twin", needs=("robosuite",)),
    Step("auto_labels", ("--seeds", "10"), ("robosuite",)),
    Step("layouts", ("--n", "100", "--workdir", f"{WORK}/layouts")),
    Step("ood_protocols", ("--episodes", "20")),
    Step(
        "adr", ("validity", "--tasks", "PickCube", "ButtonSmall", "HandlePress", "--n", "100", "--work", f"{WORK}/adr")
    ),
    Step("orientation", ("--n", "50", "--work", f"{WORK}/orientation")),
    Step(
        "orientation",
        ("--n", "50", "--work", f"{WORK}/orientation", "--env", "DemoGen/PickCube-v0", "--object-yaw", "-45", "45"),
    ),
    Step(
        "orientation",
        ("--n", "50", "--work", f"{WORK}/orientation", "--env", "DemoGen/PickCube-v0", "DemoGen/StackCube-v0")
        + ("--settle-steps", "40", "--grasp-lag"),
    ),
    Step(
        "orientation",
        ("--n", "50", "--work", f"{WORK}/orientation", "--env", "DemoGen/RobosuiteNutAssembly-v0"),
        ("robosuite",),
    ),
    Step(
        "orientation",
        (
            "--n",
            "50",
            "--work",
            f"{WORK}/orientation",
            "--env",
            "DemoGen/RobosuiteLift-v0",
            "--object-yaw",
            "-45",
            "45",
        ),
        ("robosuite",),
    ),
    Step(
        "orientation",
        ("--unrotated-replay", "--env", "DemoGen/PickCube-v0", "DemoGen/HandlePress-v0", "--n", "40")
        + ("--offsets", "-30", "-15", "0", "15", "30", "45", "--work", f"{WORK}/orientation"),
    ),
    Step(
        "obstacles",
        ("--env", "DemoGen/PickCube-v0", "DemoGen/StackCube-v0", "--n", "300", "--out-dir", f"{WORK}/obstacles"),
    ),
    Step("bimanual", ("--seeds", "50", "--workspace", "evaluation", "generation"), ("robosuite",)),
    Step("bimanual", ("--generate", "50", "--workdir", f"{WORK}/bimanual"), ("robosuite",)),
    Step("adroit", ("--seeds", "50"), ("gymnasium_robotics",)),
    Step("adroit", ("--pipeline", "100", "--workdir", f"{WORK}/adroit"), ("gymnasium_robotics",)),
    # The extensions' DP3 checks (one seed each, tens of minutes to hours on 2 cores).
    Step(
        "adr",
        (
            "policy",
            "--task",
            "PickCube",
            "--n",
            "300",
            "--budget",
            "30000",
            "--episodes",
            "30",
            "--work",
            f"{WORK}/adr",
        ),
        kind="policy",
    ),
    Step(
        "obstacle_policies",
        (
            "--data-dir",
            f"{WORK}/obstacles/PickCube",
            "--env",
            "DemoGen/PickCube-v0",
            "--pairs",
            "30000",
            "--episodes",
            "20",
        ),
        kind="policy",
    ),
    Step(
        "orientation",
        ("--policy", "--n", "300", "--pairs", "30000", "--episodes", "20", "--offsets", "0", "45", "90", "135")
        + ("--work", f"{WORK}/orientation"),
        kind="policy",
    ),
    Step(
        "orientation",
        ("--policy", "--policy-env", "DemoGen/HandlePress-v0", "--policy-yaw", "-30", "30", "--n", "300")
        + ("--pairs", "30000", "--episodes", "20", "--offsets", "-30", "0", "30", "--work", f"{WORK}/orientation"),
        kind="policy",
    ),
    Step(
        "bimanual",
        ("--policies", "--workdir", f"{WORK}/bimanual", "--pairs", "40000", "--episodes", "10", "--warmup", "100"),
        ("robosuite",),
        kind="policy",
    ),
    Step("adroit", ("--policy", "30000", "--workdir", f"{WORK}/adroit"), ("gymnasium_robotics",), "policy"),
    Step(
        "adroit",
        ("--policy", "120000", "--workdir", f"{WORK}/adroit", "--only", "demogen"),
        ("gymnasium_robotics",),
        "policy",
    ),
    # The headline table and its noisy-driver columns, then their pages and index entries from the cell files.
    Step("sim_table", ("--quick", "--jobs", "2"), kind="sim-table"),
    Step("sim_table", ("--quick", "--report-only"), kind="sim-table"),
    Step(
        "sim_table",
        ("--quick", "--env", "PickCube", "StackCube", "RobosuiteLift", "--settings", "demogen_recipe_noisy")
        + ("sources25_noisy", "--jobs", "2"),
        ("robosuite",),
        kind="sim-table",
    ),
    Step(
        "sim_table",
        ("--quick", "--env", "PickCube", "StackCube", "RobosuiteLift", "--settings", "demogen_recipe_noisy")
        + ("sources25_noisy", "--report-only"),
        ("robosuite",),
        kind="sim-table",
    ),
)


def chosen(steps: tuple[Step, ...], only: list[str] | None, policies: bool, sim_table: bool) -> list[Step]:
    """The steps to run whose modules are installed: ``only``'s scripts (every kind), else by kind."""
    kinds = {"measurement"} | ({"policy"} if policies else set()) | ({"sim-table"} if sim_table else set())
    return [
        s
        for s in steps
        if (s.script in only if only else s.kind in kinds)
        and all(importlib.util.find_spec(m) is not None for m in s.needs)
    ]


def main(argv: list[str] | None = None) -> int:
    """Command line (see the module docstring); returns the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="+", metavar="SCRIPT", help="only these scripts' steps (any kind)")
    parser.add_argument("--policies", action="store_true", help="also the extensions' DP3 checks")
    parser.add_argument("--sim-table", action="store_true", help="also the headline DP3 table")
    parser.add_argument("--workdir", type=Path, default=None, help="datasets shared by the steps (a temp folder)")
    parser.add_argument("--list", action="store_true", help="print the steps and run nothing")
    args = parser.parse_args(argv)
    unknown = sorted(set(args.only or ()) - {s.script for s in STEPS})
    if unknown:
        parser.error(f"--only: no such benchmark {unknown}; choose from {sorted({s.script for s in STEPS})}")
    steps = chosen(STEPS, args.only, args.policies, args.sim_table)
    if args.workdir is not None:
        work = args.workdir
    else:
        work = Path("WORKDIR") if args.list else Path(tempfile.mkdtemp(prefix="demogen_bench_"))
    for step in steps:
        command = step.command(work)
        print("==", " ".join(command[1:]), flush=True)
        if not args.list:
            subprocess.run(command, check=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
