"""Evaluate a policy in the Gym loop.

``python scripts/evaluate.py --env DemoGen/PickCube-v0 --policy runs/NAME/ckpt.pt --episodes 50 --seed 0 \
--report out.json --heatmap out.png``
"""

import sys

from demogen_gym.evaluation import main

if __name__ == "__main__":
    sys.exit(main())
