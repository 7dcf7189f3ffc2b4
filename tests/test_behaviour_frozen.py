"""What a refactor must not move: expert rollouts and generated datasets, hashed bit for bit.

The sim table's cells are named by the recipe of their data and keep the data's content hash
(``benchmarks/simtable/core.py``'s :func:`content_digest`); a reorganisation of the code that
changed a single bit of the data would leave the committed cells describing data the code no
longer makes. This test builds small versions of those data from the same code paths (the
scripted experts through ``collect``, the generation through ``run_generation`` with the
table's configs, the real-robot recipe through the driver) and compares their content hashes
to ``tests/golden/behaviour.json``.

A change meant to alter the data records new hashes with
``python tests/test_behaviour_frozen.py --record`` (say why in the commit: every sim-table
cell trained on the old data goes stale when the table is rerun).
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path
from typing import Any

import pytest

GOLDEN = Path(__file__).parent / "golden" / "behaviour.json"
N_GENERATED = 3
# One task per backend (MuJoCo scenes, MetaWorld's Sawyer, robosuite, the Adroit hand, two arms).
EXPERT_TASKS = ("PickCube", "ButtonSmall", "RobosuiteLift", "AdroitRelocate", "BimanualBasket")
# (task, the sim table's dataset): the table's generation configs on the source of its cells.
GENERATED = (
    ("PickCube", "generated_published"),
    ("PickCube", "generated_ok"),
    ("PickCube", "generated_twin_ok"),
    ("PickCube", "generated_simarm_ok"),
    ("ButtonSmall", "generated_ok"),
    ("RobosuiteLift", "generated_twin_ok"),
    ("BimanualBasket", "default"),
)


def _env(task: str) -> str:
    return f"DemoGen/{task}-v0"


def _attrs_digest(ds: Any, root: Path) -> str:
    """A hash of a dataset's attributes (what it says of itself), the scratch folder's path left out."""
    text = json.dumps(dict(ds.attrs), sort_keys=True, default=str).replace(str(root), "<root>")
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def behaviour(root: Path) -> dict[str, str]:
    """The content and attribute hashes of the data the current code makes, by name."""
    from benchmarks.simtable.core import (
        GENERATION_SEED,
        RECIPES,
        SOURCE_SEED,
        build_recipe,
        content_digest,
        generation_config,
    )
    from demogen_gym.cli.generate import GenerateArgs, run_generation
    from demogen_gym.data.dataset import load_dataset
    from demogen_gym.experts.collect import collect

    out: dict[str, str] = {}

    def hashes(name: str, path: Path | str) -> None:
        ds = load_dataset(path)
        out[name] = content_digest(ds)
        out[f"{name} attrs"] = _attrs_digest(ds, root)

    sources = {}
    for task in EXPERT_TASKS:
        sources[task] = root / f"{task}_source.zarr"
        collect(_env(task), episodes=1, seed=SOURCE_SEED, out=sources[task], progress=False)
        hashes(f"expert {task}", sources[task])
    for task, name in GENERATED:
        config = {} if name == "default" else generation_config(name, _env(task))
        dest = root / f"{task}_{name}.zarr"
        args = GenerateArgs(str(sources[task]), N_GENERATED, "random", False, GENERATION_SEED, config)
        run_generation(args, dest, progress=False, commit_every=2)
        hashes(f"generated {task} {name}", dest)
    identity = {
        "source": {"seed": SOURCE_SEED, "faults": {}},
        "n": N_GENERATED,
        "config": generation_config("generated_recipe", _env("PickCube")),
    }
    assert RECIPES["generated_recipe"] == type(RECIPES["generated_recipe"])()  # the recipe's driver: no faults
    recipe = build_recipe(_env("PickCube"), identity, root / "recipe_source.zarr", root / "recipe.zarr", False)
    hashes("driver source PickCube", recipe["source"])
    hashes("generated PickCube generated_recipe", recipe["path"])
    return out


@pytest.fixture(scope="module")
def current(tmp_path_factory) -> dict[str, str]:
    return behaviour(tmp_path_factory.mktemp("behaviour"))


def test_the_data_are_the_recorded_ones_bit_for_bit(current):
    golden = json.loads(GOLDEN.read_text())
    assert sorted(current) == sorted(golden), "new data: record them (python tests/test_behaviour_frozen.py --record)"
    moved = [f"{name}: {golden[name]} -> {current[name]}" for name in golden if current[name] != golden[name]]
    assert not moved, "the code now makes other data (every sim-table cell on them goes stale):\n" + "\n".join(moved)


if __name__ == "__main__":
    if sys.argv[1:] != ["--record"]:
        sys.exit("usage: python tests/test_behaviour_frozen.py --record")
    import tempfile

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    with tempfile.TemporaryDirectory() as tmp:
        hashes = behaviour(Path(tmp))
    GOLDEN.write_text(json.dumps(hashes, indent=1, sort_keys=True) + "\n")
    print("\n".join(f"{k}: {v}" for k, v in sorted(hashes.items())))
