"""Evaluate a policy in the Gym loop.

``python scripts/evaluate.py --env DemoGen/PickCube-v0 --policy runs/NAME/ckpt.pt --episodes 50 --seed 0 \
--report out.json --heatmap out.png``

``--grid 5`` instead of ``--episodes`` evaluates on the paper's uniform 5 x 5 grid per object
(25 episodes) and the heatmap colours each cell by its success rate.

Out-of-distribution protocols (:mod:`demogen_gym.learning.evaluation_protocols`): ``--yaw-offsets 45 90 135``
(every configuration once per offset, success per offset), ``--disturb K [--disturb-radius M]``
(the object moved K times per episode), ``--obstacles FILE`` (obstacles in the sim, contacts
counted). ``--workers N [--ray-address A]`` runs the episodes on Ray; the report is the same.
"""

import sys

if __name__ == "__main__":
    import _startup  # first: a Ctrl-C during the imports below is one line too

    _startup.guard()
    from demogen_gym.cli.args import run_script

    sys.exit(run_script("evaluate"))
