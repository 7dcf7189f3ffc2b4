"""The code versions a benchmark cell's identity holds: each must change whenever its behaviour does.

``EVALUATION_VERSION`` and ``TRAINING_VERSION`` are in every sim-table cell's identity; a cell
made under another version is stale. A version that stays while the behaviour changes would pass
old cells off as current, so this test pins a fingerprint of each behaviour to its version in
``tests/golden/code_versions.json``:

* evaluation: a tiny DP3 policy evaluated on PickCube under the held-out protocol (configurations,
  reset seeds, and the EE positions the policy drove the arm to at every step);
* training: the loss curve and parameter checksum of a tiny DP3 trained on one collected demo.

When a change moves a fingerprint, raise the version in the code and record the new one:
``python tests/test_code_versions.py --record`` (it adds entries for new versions and refuses to
rewrite a recorded one).
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest
import torch

from demogen_gym.experts.collect import collect
from demogen_gym.learning.evaluation import EVALUATION_VERSION, dataset_hold_out, evaluate
from demogen_gym.learning.evaluation_protocols import EpisodeProtocol
from demogen_gym.learning.training import TRAINING_VERSION, train
from demogen_gym.policies.dp3 import get_config

GOLDEN = Path(__file__).parent / "golden" / "code_versions.json"
ENV = "DemoGen/PickCube-v0"
TINY = dict(
    down_dims=(16, 32),
    encoder_channels=(16, 32),
    encoder_output_dim=16,
    state_mlp_dims=(16,),
    diffusion_step_embed_dim=16,
    batch_size=16,
    lr_warmup_steps=5,
)
DECIMALS = 5  # float fingerprints are rounded: the same code on another CPU may differ in the last bits


class _Trajectory(EpisodeProtocol):
    """Records the EE position after every step (what the policy's actions did)."""

    name: ClassVar[str] = "trajectory"

    def on_reset(self, env: Any, episode: Any, obs: Any) -> None:
        self._ee: list[list[float]] = []

    def on_step(self, env: Any, episode: Any, step: int, obs: Any, info: Any) -> None:
        self._ee.append(np.round(np.asarray(obs["agent_pos"][:3], float), DECIMALS).tolist())

    def episode_record(self) -> dict[str, Any]:
        return {"ee": self._ee}

    def summary(self, results: Any) -> dict[str, Any]:
        return {}


def _digest(value: Any) -> str:
    return hashlib.sha256(json.dumps(value, sort_keys=True).encode()).hexdigest()[:16]


def fingerprints(root: Path) -> dict[str, dict[str, Any]]:
    """The current code's fingerprints, keyed by kind then version."""
    torch.set_num_threads(1)
    source = root / "source.zarr"
    collect(ENV, episodes=1, seed=0, out=source, progress=False)
    result = train([source], root / "run", get_config("cpu", **TINY), 20 * 16, seed=0, progress=False)
    params = torch.load(result.checkpoint, map_location="cpu", weights_only=False)
    state = params["state_dict"]  # the weights the policy runs with (the EMA where on)
    checksum = float(sum(v.double().abs().sum() for v in state.values() if torch.is_tensor(v)))
    training = {"losses": [round(float(x), DECIMALS) for x in result.losses], "checksum": round(checksum, 3)}
    report = evaluate(
        ENV,
        str(result.checkpoint),
        3,
        max_episode_steps=6,
        progress=False,
        protocols=[_Trajectory()],
        hold_out=[dataset_hold_out(source)],
    )
    evaluation = {
        "configurations": [np.round(np.asarray(r.object_poses["cube"]), DECIMALS).tolist() for r in report.results],
        "seeds": [r.seed for r in report.results],
        "trajectories": _digest([r.extra["trajectory"]["ee"] for r in report.results]),
    }
    return {"evaluation": {str(EVALUATION_VERSION): evaluation}, "training": {str(TRAINING_VERSION): training}}


@pytest.fixture(scope="module")
def current(tmp_path_factory):
    return fingerprints(tmp_path_factory.mktemp("versions"))


@pytest.mark.parametrize("kind", ["evaluation", "training"])
def test_the_behaviour_under_each_version_is_the_recorded_one(current, kind):
    golden = json.loads(GOLDEN.read_text())
    ((version, now),) = current[kind].items()
    assert version in golden[kind], (
        f"{kind} version {version} has no fingerprint: record it (python tests/test_code_versions.py --record)"
    )
    recorded = golden[kind][version]
    if kind == "training":
        np.testing.assert_allclose(now["losses"], recorded["losses"], atol=2 * 10**-DECIMALS)
        assert now["checksum"] == pytest.approx(recorded["checksum"], rel=1e-6)
    else:
        assert now == recorded, (
            f"the evaluation behaves differently under EVALUATION_VERSION {version}: raise the version "
            "(every benchmark cell made under the old one goes stale) and record the new fingerprint"
        )


def test_the_recorder_refuses_to_rewrite_a_recorded_version(tmp_path):
    path = tmp_path / "golden.json"
    path.write_text(json.dumps({"evaluation": {"2": {"x": 1}}, "training": {}}))
    with pytest.raises(SystemExit, match="evaluation version 2 is recorded with another fingerprint"):
        record({"evaluation": {"2": {"x": 2}}, "training": {"1": {"y": 0}}}, path)
    assert record({"evaluation": {"2": {"x": 1}}, "training": {"1": {"y": 0}}}, path) == ["training 1"]
    assert json.loads(path.read_text())["training"] == {"1": {"y": 0}}


def record(current: dict[str, dict[str, Any]], path: Path = GOLDEN) -> list[str]:
    """Add the fingerprints of versions not recorded yet; refuse to change a recorded one. Returns what was added."""
    golden = json.loads(path.read_text()) if path.is_file() else {"evaluation": {}, "training": {}}
    added = []
    for kind, by_version in current.items():
        for version, value in by_version.items():
            old = golden.setdefault(kind, {}).get(version)
            if old is None:
                golden[kind][version] = value
                added.append(f"{kind} {version}")
            elif old != value and kind == "evaluation":
                raise SystemExit(
                    f"{path}: evaluation version {version} is recorded with another fingerprint; the behaviour "
                    "changed: raise EVALUATION_VERSION instead of rewriting the record"
                )
    path.write_text(json.dumps(golden, indent=1, sort_keys=True) + "\n")
    return added


if __name__ == "__main__":
    import tempfile

    if sys.argv[1:] != ["--record"]:
        raise SystemExit("usage: python tests/test_code_versions.py --record")
    with tempfile.TemporaryDirectory() as tmp:
        print("added:", record(fingerprints(Path(tmp))) or "nothing (every version is recorded)")
