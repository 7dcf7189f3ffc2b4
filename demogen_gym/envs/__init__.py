"""Layer 2, environments: the DemoGen tasks on four simulator backends and the real robot.

MuJoCo scenes, MetaWorld's Sawyer, robosuite and gymnasium-robotics' Adroit hand, one and two
arms, and :mod:`.real_robot` with its drivers: all with the same spaces (:mod:`.spaces`),
registered as ``DemoGen/*`` ids (:mod:`.registry`).
"""
