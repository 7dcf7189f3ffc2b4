"""demogen-gym: DemoGen as Gymnasium environment wrappers plus a data-generation layer.

Importing the package registers the ``DemoGen/*`` environment ids with Gymnasium.

The package is in layers, each importing only from those below it (``tests/test_layers.py``):

0. :mod:`.exceptions`, :mod:`.geometry`, :mod:`.data` — errors, poses, clouds, cameras,
   object ranges, keys, layouts, datasets;
1. :mod:`.generation` — the DemoGen core, pure numpy (no simulator, no Ray, no CLI);
2. :mod:`.envs`, :mod:`.wrappers`, :mod:`.robots`, :mod:`.distributed` — simulators, the real
   robot, arm models that need a simulator, Ray;
3. :mod:`.experts`, :mod:`.policies`, :mod:`.learning`, :mod:`.interop` — scripted experts,
   learned policies, training, evaluation, pictures, other formats;
4. :mod:`.cli` — the command-line programs (and, outside the package, ``scripts/`` and
   ``benchmarks/``).
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import os
import sys
import warnings

# MuJoCo picks its GL backend when first imported; headless EGL (software llvmpipe on a
# CPU machine) is the one that works everywhere here. A user's own choice wins.
os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"

MOVED: dict[str, str] = {
    "demogen_gym.arm_calibration": "demogen_gym.robots.arm_calibration",
    "demogen_gym.arm_simulation": "demogen_gym.robots.arm_simulation",
    "demogen_gym.camera": "demogen_gym.geometry.camera",
    "demogen_gym.cli_args": "demogen_gym.cli.args",
    "demogen_gym.collect": "demogen_gym.experts.collect",
    "demogen_gym.console": "demogen_gym.cli.console",
    "demogen_gym.dataset": "demogen_gym.data.dataset",
    "demogen_gym.driver_evaluation": "demogen_gym.learning.driver_evaluation",
    "demogen_gym.driver_recording": "demogen_gym.robots.driver_recording",
    "demogen_gym.evaluation": "demogen_gym.learning.evaluation",
    "demogen_gym.evaluation_protocols": "demogen_gym.learning.evaluation_protocols",
    "demogen_gym.generation.cli": "demogen_gym.cli.generate",
    "demogen_gym.held_out": "demogen_gym.data.held_out",
    "demogen_gym.ik": "demogen_gym.envs.ik",
    "demogen_gym.intervals": "demogen_gym.learning.intervals",
    "demogen_gym.keys": "demogen_gym.data.keys",
    "demogen_gym.layout": "demogen_gym.data.layout",
    "demogen_gym.pointcloud": "demogen_gym.geometry.pointcloud",
    "demogen_gym.policies.adroit_relocate": "demogen_gym.experts.adroit_relocate",
    "demogen_gym.policies.assembly": "demogen_gym.experts.assembly",
    "demogen_gym.policies.base": "demogen_gym.experts.base",
    "demogen_gym.policies.bimanual_basket": "demogen_gym.experts.bimanual_basket",
    "demogen_gym.policies.box_lid": "demogen_gym.experts.box_lid",
    "demogen_gym.policies.button_small": "demogen_gym.experts.button_small",
    "demogen_gym.policies.drawer_close": "demogen_gym.experts.drawer_close",
    "demogen_gym.policies.faucet_open": "demogen_gym.experts.faucet_open",
    "demogen_gym.policies.handle_press": "demogen_gym.experts.handle_press",
    "demogen_gym.policies.pick_cube": "demogen_gym.experts.pick_cube",
    "demogen_gym.policies.robosuite_lift": "demogen_gym.experts.robosuite_lift",
    "demogen_gym.policies.robosuite_nut_assembly": "demogen_gym.experts.robosuite_nut_assembly",
    "demogen_gym.policies.robosuite_stack": "demogen_gym.experts.robosuite_stack",
    "demogen_gym.policies.stack_cube": "demogen_gym.experts.stack_cube",
    "demogen_gym.pose": "demogen_gym.geometry.pose",
    "demogen_gym.ray_watchdog": "demogen_gym.distributed.watchdog",
    "demogen_gym.robot_model_arm": "demogen_gym.robots.robot_model_arm",
    "demogen_gym.safe_io": "demogen_gym.data.safe_io",
    "demogen_gym.sim_recording": "demogen_gym.experts.sim_recording",
    "demogen_gym.training": "demogen_gym.learning.training",
    "demogen_gym.validation": "demogen_gym.learning.validation",
    "demogen_gym.visualize": "demogen_gym.learning.visualize",
    "demogen_gym.workspace": "demogen_gym.geometry.workspace",
}
"""Module paths before the layering (issue 35) and where each module is now.

An old path still imports, as the same module object (so that pickles, ``isinstance`` and
``mock.patch`` agree), with one :class:`DeprecationWarning` per path."""


class _MovedModules(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Resolves an old module path of :data:`MOVED` to the module at its new path."""

    def find_spec(
        self, fullname: str, path: object = None, target: object = None
    ) -> importlib.machinery.ModuleSpec | None:
        if fullname not in MOVED:
            return None
        return importlib.util.spec_from_loader(fullname, self)

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> object:
        warnings.warn(f"{spec.name} moved to {MOVED[spec.name]}", DeprecationWarning, stacklevel=2)
        return importlib.import_module(MOVED[spec.name])

    def exec_module(self, module: object) -> None:
        """Nothing to run: the module was executed under its new name."""


if not any(isinstance(f, _MovedModules) for f in sys.meta_path):
    sys.meta_path.append(_MovedModules())

from demogen_gym.envs.registration import register_envs  # noqa: E402

register_envs()
