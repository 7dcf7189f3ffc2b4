"""robomimic 0.3.0 on an export, in a process of its own (tests/test_robomimic_interop.py runs it).

robomimic, its torchvision and tensorboardX live in ``VENV/robomimic-site`` (scripts/setup.sh,
requirements/robomimic.txt), which only this script's processes put on their path: the
torchvision there is PyPI's torchvision 0.28.0, the wheel that pairs with torch 2.13.0, but a
CUDA build whose ``_C.so`` links ``libtorch_cuda.so`` / ``libc10_cuda.so``, which torch
2.13.0+cpu does not have. torchvision then runs without its C++ ops (``nms``, ``roi_align``
and the other detection ops, which robomimic's BC never calls), except that its
``_meta_registrations`` registers fake kernels for ``torchvision::nms`` and ``qnms`` on import
whether or not the ops loaded, and that fails on an undeclared op. :func:`declare_torchvision_ops`
declares those two schemas (no kernels) first, only where ``_C.so`` does not load; everything
else — torchvision's transforms and models that robomimic imports, and all of robomimic — is
the installed packages' own code.

Usage::

    robomimic_child.py read HDF5 OUT_DIR    # get_env_metadata_from_dataset,
                                            # get_shape_metadata_from_dataset and
                                            # SequenceDataset (defaults) on mask/train and
                                            # mask/valid -> OUT_DIR/read.json, OUT_DIR/<mask>.npz;
                                            # BC's config for `train` -> OUT_DIR/bc.json
    robomimic_child.py train CONFIG OUT_DIR # robomimic/scripts/train.py --config CONFIG, then its
                                            # checkpoint through policy_from_checkpoint
                                            # -> OUT_DIR/policy.json
"""

import importlib.util
import json
import runpy
import sys
from pathlib import Path

import numpy as np
import torch

OBS_KEYS = ("agent_pos", "point_cloud", "point_labels")
TRAIN_OBS_KEYS = ["agent_pos", "point_cloud"]  # the policy's inputs
DATASET_KEYS = ("actions", "rewards", "dones")  # BC's config.train.dataset_keys
_TORCHVISION_LIB = None  # the torch.library.Library that holds the declarations (alive while it is)


def declare_torchvision_ops() -> bool:
    """Declares ``torchvision::nms`` / ``qnms`` where torchvision's C++ ops do not load (see above).

    Returns:
        Whether they were declared (False: ``_C.so`` loads, torchvision declares them itself).
    """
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


def read(hdf5: str, out: Path) -> None:
    """robomimic's file_utils metadata and ``SequenceDataset`` items on both masks, and BC's config."""
    import robomimic
    import robomimic.utils.file_utils as file_utils
    import robomimic.utils.obs_utils as obs_utils
    from robomimic.config import config_factory
    from robomimic.utils.dataset import SequenceDataset

    obs_utils.initialize_obs_utils_with_obs_specs({"obs": {"low_dim": list(OBS_KEYS)}})
    shape = file_utils.get_shape_metadata_from_dataset(hdf5, all_obs_keys=list(OBS_KEYS))
    report = {
        "robomimic": robomimic.__version__,
        "env_meta": file_utils.get_env_metadata_from_dataset(hdf5),
        "ac_dim": shape["ac_dim"],
        "all_shapes": {k: list(v) for k, v in shape["all_shapes"].items()},
        "demos": {},
    }
    for mask in ("train", "valid"):
        # SequenceDataset's own defaults (load_next_obs=True, seq_length=1, no cache) but the mask.
        ds = SequenceDataset(hdf5, obs_keys=OBS_KEYS, dataset_keys=DATASET_KEYS, filter_by_attribute=mask)
        report["demos"][mask] = list(ds.demos)
        items = [ds[i] for i in range(len(ds))]
        arrays = {k: np.stack([it[k][0] for it in items]) for k in DATASET_KEYS}
        for group in ("obs", "next_obs"):
            arrays.update({f"{group}/{k}": np.stack([it[group][k][0] for it in items]) for k in OBS_KEYS})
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
        config.observation.modalities.obs.low_dim = TRAIN_OBS_KEYS
    (out / "bc.json").write_text(json.dumps(config, indent=1))
    (out / "read.json").write_text(json.dumps(report))


def train(config: str, out: Path) -> None:
    """robomimic's ``scripts/train.py`` as ``__main__``, then its checkpoint as a rollout policy."""
    import robomimic
    import robomimic.utils.file_utils as file_utils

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
    action = policy({k: np.zeros(shapes[k], np.float32) for k in TRAIN_OBS_KEYS})
    report = {"checkpoints": [p.name for p in ckpts], "action_shape": list(np.shape(action))}
    report["env_meta"] = ckpt["env_metadata"]
    (out / "policy.json").write_text(json.dumps(report))


if __name__ == "__main__":
    declare_torchvision_ops()
    command, arg, out_dir = sys.argv[1:4]
    {"read": read, "train": train}[command](arg, Path(out_dir))
