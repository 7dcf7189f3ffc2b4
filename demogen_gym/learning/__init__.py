"""Layer 3, learning and its measures.

DP3 training (:mod:`.training`), evaluation in the Gym
loop (:mod:`.evaluation`) with its out-of-distribution protocols (:mod:`.evaluation_protocols`)
and intervals (:mod:`.intervals`), replay validation of generated demos (:mod:`.validation`),
closed-loop evaluation through a robot driver (:mod:`.driver_evaluation`) and pictures
(:mod:`.visualize`).

The policies themselves: :mod:`demogen_gym.policies` (learned) and :mod:`demogen_gym.experts`
(scripted, privileged).
"""
