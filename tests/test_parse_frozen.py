"""The parse (segments, tracking response, point membership, every array ``parse_source`` makes) against the
outputs of its first implementation, frozen in ``tests/golden/parse_outputs.json``.

The parse was made fast (the candidate responses built once per process, the steady offset taken out of the
targets once, only the carried frames rotated); what it computes must not move, since every generated
dataset, and so every sim-table cell's data hash, depends on it. The sources are collected here (the experts
and the envs are deterministic in the seed). ``python tests/test_parse_frozen.py --record`` writes the golden
file; it was written by the implementation before the change (commit 8c44d2f); the values of the outputs
fitted through BLAS were taken from that commit's code again, on the machine of CI (AMD EPYC, 2026-12-25),
where they equal this implementation's bit for bit.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from demogen_gym.data.dataset import load_dataset
from demogen_gym.experts.collect import collect
from demogen_gym.generation.dataset_io import source_from_dataset
from demogen_gym.generation.observation_synthesis import estimate_tracking_response
from demogen_gym.generation.pipeline import GenerationConfig, parse_source

GOLDEN = Path(__file__).parent / "golden" / "parse_outputs.json"
SOURCES = [
    ("DemoGen/PickCube-v0", 0),
    ("DemoGen/PickCube-v0", 5),
    ("DemoGen/StackCube-v0", 0),
    ("DemoGen/Assembly-v0", 0),
    ("DemoGen/DrawerClose-v0", 0),
    ("DemoGen/RobosuiteLift-v0", 0),
    ("DemoGen/RobosuiteNutAssembly-v0", 0),
]


BLAS_FITTED = ("response", "source_response")
"""Outputs fitted by least squares through BLAS: their last bits follow the CPU's BLAS kernels (the golden
digests, recorded on an Intel Xeon, missed by ~1e-16 on an AMD EPYC, where the first implementation and this
one agree bit for bit). They are frozen as values and compared within :data:`RTOL`; every other output by its
bytes."""
RTOL = 1e-9


def parse_outputs(path: Path) -> tuple[dict[str, str], dict[str, list]]:
    """``parse_source`` on episode 0 of ``path``: a hash of each output's bytes (segments: their repr), and the
    values of the :data:`BLAS_FITTED` ones (not hashed)."""
    ds = load_dataset(path)
    source = source_from_dataset(ds, 0)
    config = GenerationConfig(
        parse_threshold=float(ds.attrs["parse_distance"]), parse_metric=str(ds.attrs.get("parse_metric", "centre"))
    )
    parsed = parse_source(source, config)
    out = {"segments": repr([(s.kind, s.start, s.end, s.obj) for s in parsed.segments])}
    values: dict[str, list] = {}
    for field in dataclasses.fields(parsed.analysis):
        value = getattr(parsed.analysis, field.name)
        if field.name in BLAS_FITTED and isinstance(value, np.ndarray):
            values[field.name] = value.tolist()
        elif isinstance(value, np.ndarray):
            out[field.name] = hashlib.sha256(np.ascontiguousarray(value).tobytes()).hexdigest()[:16]
        elif value is None or isinstance(value, (int, float)):
            out[field.name] = repr(value)
    return out, values


def _collect(task: str, seed: int, root: Path) -> Path:
    out = root / f"{task.split('/')[1]}-{seed}.zarr"
    collect(task, 1, seed, out, progress=False)
    return out


@pytest.mark.parametrize(("task", "seed"), SOURCES, ids=[f"{t.split('/')[1]}-{s}" for t, s in SOURCES])
def test_the_parse_gives_what_its_first_implementation_gave(task, seed, tmp_path):
    golden = json.loads(GOLDEN.read_text())[f"{task}:{seed}"]
    digests, values = parse_outputs(_collect(task, seed, tmp_path))
    assert digests == golden["digests"]
    assert set(values) == set(golden["values"])
    for name, value in values.items():
        np.testing.assert_allclose(value, golden["values"][name], rtol=RTOL, atol=0, err_msg=name)


def test_a_source_that_never_moves_gets_the_pure_delay_whatever_the_rounding():
    from demogen_gym.generation.source import SourceDemo

    t = 60
    pose = np.array([0.1, 0.6, 0.2, 0.0, 1.0, 0.0, 0.0, -1.0])  # an arm at rest on its target
    source = SourceDemo(
        actions=np.tile(pose, (t, 1)),
        agent_pos=np.tile(pose, (t, 1)) + 1e-17,
        point_clouds=np.zeros((t, 8, 3), np.float32),
        first_frame_labels=np.ones(8, np.int32),
        object_poses=np.array([[0.0, 0.6, 0.02, 1.0, 0.0, 0.0, 0.0]]),
        object_names=("cube",),
    )
    weights = estimate_tracking_response(source)
    assert weights[0] == 1.0 and not weights[1:].any()  # every candidate explains it: the first, no lag


if __name__ == "__main__" and "--record" in sys.argv:
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        record = {}
        for t, s in SOURCES:
            digests, values = parse_outputs(_collect(t, s, Path(tmp)))
            record[f"{t}:{s}"] = {"digests": digests, "values": values}
    GOLDEN.write_text(json.dumps(record, indent=1, sort_keys=True) + "\n")
    print(f"{len(record)} sources -> {GOLDEN}")
