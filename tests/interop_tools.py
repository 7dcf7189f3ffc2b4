"""robomimic 0.3.0 and lerobot 0.4.4 run on our exports, each in a process of its own.

The tests import :func:`run_tool` and :data:`needs_tools`; ``run_tool`` runs this file as a
script with ``VENV/interop-site`` first on its path. That folder holds robomimic, lerobot,
torchvision and what else requirements/interop-tools.txt lists, installed ``--no-deps`` by
scripts/setup.sh; nothing else puts it on its path, because its torchvision cannot be
imported as it is: it is PyPI's torchvision 0.28.0, the wheel that pairs with torch 2.13.0,
but a CUDA build whose ``_C.so`` links ``libtorch_cuda.so`` / ``libc10_cuda.so``, which torch
2.13.0+cpu does not have. torchvision then runs without its C++ ops (``nms``, ``roi_align``
and the other detection ops, which neither robomimic's BC nor LeRobot's dataset calls),
except that its ``_meta_registrations`` registers fake kernels for ``torchvision::nms`` and
``qnms`` on import whether or not the ops loaded, which fails on an undeclared op.
:func:`declare_torchvision_ops` declares those two schemas (no kernels) first, only where
``_C.so`` does not load. Everything else — torchvision's transforms and models that both
libraries import, all of robomimic and of lerobot — is the installed packages' own code.

Commands (``python tests/interop_tools.py COMMAND ARG OUT_DIR``)::

    robomimic-read HDF5 OUT_DIR    # get_env_metadata_from_dataset,
                                   # get_shape_metadata_from_dataset and SequenceDataset
                                   # (defaults) on mask/train and mask/valid
                                   # -> OUT_DIR/read.json, OUT_DIR/<mask>.npz; BC's config for
                                   # robomimic-train -> OUT_DIR/bc.json
    robomimic-train CONFIG OUT_DIR # robomimic/scripts/train.py --config CONFIG, then its
                                   # checkpoint through policy_from_checkpoint
                                   # -> OUT_DIR/policy.json
    lerobot ROOT OUT_DIR           # LeRobotDataset(root=ROOT), every item
                                   # -> OUT_DIR/lerobot.json, OUT_DIR/lerobot.npz; then
                                   # dataset_tools.delete_episodes(episode 1) into
                                   # OUT_DIR/deleted and LeRobotDataset on that (or the
                                   # error it stops on) -> OUT_DIR/deleted.json
"""

import importlib.util
import json
import os
import runpy
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

SITE = Path(sys.prefix) / "interop-site"
needs_tools = pytest.mark.skipif(
    not (SITE / "robomimic").is_dir() or not (SITE / "lerobot").is_dir(),
    reason=f"requirements/interop-tools.txt is not installed in {SITE} (scripts/setup.sh installs it)",
)
ROBOMIMIC_OBS_KEYS = ("agent_pos", "point_cloud", "point_labels")
ROBOMIMIC_TRAIN_OBS_KEYS = ["agent_pos", "point_cloud"]  # the policy's inputs
ROBOMIMIC_DATASET_KEYS = ("actions", "rewards", "dones")  # BC's config.train.dataset_keys
_TORCHVISION_LIB = None  # the torch.library.Library that holds the declarations (alive while it is)


def run_tool(command: str, arg: str | Path, out: Path) -> str:
    """Runs ``command`` of this file in a subprocess with the interop tools on its path.

    Args:
        command: one of the commands above.
        arg: its input (a file or directory).
        out: its output directory.

    Returns:
        Its stdout (the test fails, with its output, if it exits non-zero).
    """
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join(filter(None, [str(SITE), os.environ.get("PYTHONPATH")])),
        # LeRobot and datasets never reach the Hub here, and keep their caches in the test's folder.
        "HF_HUB_OFFLINE": "1",
        "HF_HOME": str(out / "hf"),
    }
    run = subprocess.run(
        [sys.executable, __file__, command, str(arg), str(out)], env=env, capture_output=True, text=True
    )
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    return run.stdout


def declare_torchvision_ops() -> bool:
    """Declares ``torchvision::nms`` / ``qnms`` where torchvision's C++ ops do not load (see above).

    Returns:
        Whether they were declared (False: ``_C.so`` loads, and torchvision declares them itself).
    """
    import torch

    global _TORCHVISION_LIB
    spec = importlib.util.find_spec("torchvision")
    lib = next(Path(spec.submodule_search_locations[0]).glob("_C*.so"))
    try:
        torch.ops.load_library(str(lib))
        return False
    except OSError:
        pass
    _TORCHVISION_LIB = torch.library.Library("torchvision", "DEF")
    for op in ("nms", "qnms"):
        _TORCHVISION_LIB.define(f"{op}(Tensor dets, Tensor scores, float iou_threshold) -> Tensor")
    return True


def robomimic_read(hdf5: str, out: Path) -> None:
    """robomimic's file_utils metadata and ``SequenceDataset`` items on both masks, and BC's config."""
    import robomimic
    import robomimic.utils.file_utils as file_utils
    import robomimic.utils.obs_utils as obs_utils
    from robomimic.config import config_factory
    from robomimic.utils.dataset import SequenceDataset

    obs_utils.initialize_obs_utils_with_obs_specs({"obs": {"low_dim": list(ROBOMIMIC_OBS_KEYS)}})
    shape = file_utils.get_shape_metadata_from_dataset(hdf5, all_obs_keys=list(ROBOMIMIC_OBS_KEYS))
    report = {
        "robomimic": robomimic.__version__,
        "env_meta": file_utils.get_env_metadata_from_dataset(hdf5),
        "ac_dim": shape["ac_dim"],
        "all_shapes": {k: list(v) for k, v in shape["all_shapes"].items()},
        "demos": {},
    }
    for mask in ("train", "valid"):
        # SequenceDataset's own defaults (load_next_obs=True, seq_length=1, no cache) but the mask.
        ds = SequenceDataset(
            hdf5, obs_keys=ROBOMIMIC_OBS_KEYS, dataset_keys=ROBOMIMIC_DATASET_KEYS, filter_by_attribute=mask
        )
        report["demos"][mask] = list(ds.demos)
        items = [ds[i] for i in range(len(ds))]
        arrays = {k: np.stack([it[k][0] for it in items]) for k in ROBOMIMIC_DATASET_KEYS}
        for group in ("obs", "next_obs"):
            arrays.update({f"{group}/{k}": np.stack([it[group][k][0] for it in items]) for k in ROBOMIMIC_OBS_KEYS})
        np.savez(out / f"{mask}.npz", **arrays)
    config = config_factory("bc")
    with config.values_unlocked():
        # BC's defaults, made tiny: one epoch of 5 steps, CPU, no rollouts (no DemoGen env in
        # robomimic's EnvUtils), validation on mask/valid, a checkpoint after the epoch.
        config.train.data = hdf5
        config.train.output_dir = str(out / "trained")
        config.train.cuda = False
        config.train.batch_size = 2
        config.train.num_epochs = 1
        config.train.hdf5_filter_key = "train"
        config.train.hdf5_validation_filter_key = "valid"
        config.experiment.validate = True
        config.experiment.rollout.enabled = False
        config.experiment.epoch_every_n_steps = 5
        config.experiment.validation_epoch_every_n_steps = 1
        config.experiment.save.epochs = [1]
        config.experiment.logging.terminal_output_to_txt = False
        config.algo.actor_layer_dims = [32, 32]
        config.observation.modalities.obs.low_dim = ROBOMIMIC_TRAIN_OBS_KEYS
    (out / "bc.json").write_text(json.dumps(config, indent=1))
    (out / "read.json").write_text(json.dumps(report))


def robomimic_train(config: str, out: Path) -> None:
    """robomimic's ``scripts/train.py`` as ``__main__``, then its checkpoint as a rollout policy."""
    import robomimic
    import robomimic.utils.file_utils as file_utils
    import torch

    script = Path(robomimic.__file__).parent / "scripts" / "train.py"
    argv, sys.argv = sys.argv, [str(script), "--config", config]
    try:
        runpy.run_path(str(script), run_name="__main__")
    finally:
        sys.argv = argv
    sys.stdout.flush()
    ckpts = sorted(Path(json.loads(Path(config).read_text())["train"]["output_dir"]).rglob("*.pth"))
    policy, ckpt = file_utils.policy_from_checkpoint(ckpt_path=str(ckpts[-1]), device=torch.device("cpu"))
    policy.start_episode()
    shapes = ckpt["shape_metadata"]["all_shapes"]
    action = policy({k: np.zeros(shapes[k], np.float32) for k in ROBOMIMIC_TRAIN_OBS_KEYS})
    report = {"checkpoints": [p.name for p in ckpts], "action_shape": list(np.shape(action))}
    report["env_meta"] = ckpt["env_metadata"]
    (out / "policy.json").write_text(json.dumps(report))


def _lerobot_items(ds) -> tuple[dict, dict]:
    """Every item of a ``LeRobotDataset``: its tensors stacked, and its strings."""
    items = [ds[i] for i in range(len(ds))]
    arrays = {k: np.stack([it[k].numpy() for it in items]) for k, v in items[0].items() if hasattr(v, "numpy")}
    strings = {k: [it[k] for it in items] for k, v in items[0].items() if isinstance(v, str)}
    return arrays, strings


def lerobot(root: str, out: Path) -> None:
    """``LeRobotDataset(repo_id, root=root)`` item by item, then ``delete_episodes`` of episode 1."""
    import lerobot
    from lerobot.datasets.dataset_tools import delete_episodes
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("demogen/export", root=root)
    arrays, strings = _lerobot_items(ds)
    np.savez(out / "lerobot.npz", **arrays)
    report = {
        "lerobot": lerobot.__version__,
        "num_episodes": ds.num_episodes,
        "num_frames": ds.num_frames,
        "fps": ds.fps,
        "features": sorted(ds.features),
        "tasks": list(ds.meta.tasks.index),
        "strings": strings,
    }
    (out / "lerobot.json").write_text(json.dumps(report))
    try:
        delete_episodes(ds, [1], output_dir=out / "deleted", repo_id="demogen/deleted")
    except Exception as err:  # noqa: BLE001  (the test reads which error LeRobot stops on)
        (out / "deleted.json").write_text(json.dumps({"error": type(err).__name__}))
        return
    kept = LeRobotDataset("demogen/deleted", root=out / "deleted")
    arrays, strings = _lerobot_items(kept)
    report = {
        "num_episodes": kept.num_episodes,
        "episode_index": arrays["episode_index"].tolist(),
        "state": arrays["observation.state"].tolist(),
        "tasks": strings["task"],
    }
    (out / "deleted.json").write_text(json.dumps(report))


if __name__ == "__main__":
    declare_torchvision_ops()
    command, arg, out_dir = sys.argv[1:4]
    commands = {
        "robomimic-read": robomimic_read,
        "robomimic-train": robomimic_train,
        "lerobot": lerobot,
    }
    commands[command](arg, Path(out_dir))
