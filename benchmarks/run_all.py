"""Run every benchmark in turn (each rewrites its section of RESULTS.md)."""

import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).parent
for script in ("env_speed.py", "expert_success.py", "synthesis_speed.py", "validation_figures.py"):
    print(f"== {script}", flush=True)
    subprocess.run([sys.executable, str(HERE / script)], check=True)
