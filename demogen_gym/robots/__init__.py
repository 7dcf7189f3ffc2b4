"""Layer 2, robots: arm models that need a simulator and recording through a robot driver.

* :mod:`.arm_simulation` — the EE poses a simulated arm reaches for the targets (the twin);
* :mod:`.robot_model_arm` — the twin built from robosuite's robot models;
* :mod:`.arm_calibration` — an arm model fitted from a calibration run;
* :mod:`.driver_recording` — a source demonstration recorded through the real-robot env.

The real-robot env and its drivers are environments: :mod:`demogen_gym.envs.real_robot`.
"""
