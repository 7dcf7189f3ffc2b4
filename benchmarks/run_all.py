"""Run every benchmark in turn (each rewrites its section of RESULTS.md), MetaWorld then robosuite."""

import importlib.util
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).parent
SCRIPTS = {
    "env_speed.py": "Env speed",
    "expert_success.py": "Expert success",
    "synthesis_speed.py": None,
    "validation_figures.py": "Generated-demo validation",
}
ROBOSUITE = ("DemoGen/RobosuiteLift-v0", "DemoGen/RobosuiteStack-v0", "DemoGen/RobosuiteNutAssembly-v0")

for script in SCRIPTS:
    print(f"== {script}", flush=True)
    subprocess.run([sys.executable, str(HERE / script)], check=True)
if importlib.util.find_spec("robosuite") is not None:
    for script, section in SCRIPTS.items():
        if section is None:
            continue
        print(f"== {script} (robosuite)", flush=True)
        command = [sys.executable, str(HERE / script), "--env", *ROBOSUITE, "--section", f"{section} (robosuite)"]
        subprocess.run(command, check=True)
