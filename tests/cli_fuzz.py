"""Seeded, bounded fuzzing of every command's arguments and of damaged datasets (issue 37 item 9).

Two batteries, shared by ``tests/test_cli_fuzz.py`` (a fixed small sample in ``make test``, every
case with ``-m slow``) and ``benchmarks/reliability.py`` (its page's tried / clean / broken):

* **CLI arguments** (:func:`cli_cases`): for every command of
  :data:`~demogen_gym.cli.args.COMMANDS`, a valid argument vector mutated one option at a time
  (wrong types; negative, zero, huge, NaN and infinite numbers; 2**70 seeds; empty strings; bad
  JSON for ``--env-kwargs`` and ``--set``; unknown env ids; paths that are missing, directories,
  files of the wrong kind or suffix, or the command's own input) and as a whole (a required
  option dropped, an unknown flag, a stray word);
* **damaged datasets** (:func:`damage_cases`): a valid dataset damaged one way (chunk files cut,
  deleted, garbled, bit-flipped, swapped or taken from elsewhere; metadata edited; attributes
  of the wrong type or value; wrong dtypes and shapes; NaN, inf, zero quaternions, labels out
  of range) and given to a command that reads datasets, or to ``load_dataset`` +
  ``check_dataset`` themselves (in a forked child).

Every command case runs the real script (``python scripts/<command>.py``) in a subprocess with a
timeout, in a folder of its own, and :func:`classify` judges it. **Clean**: exit 0 where the input
may be valid, or exit 1/2 whose last stderr line is one error line naming the option, value or
file, with no traceback anywhere. **Broken**: a traceback, a timeout, a signal, exit 0 for an
input that must be refused (every damaged dataset), an error line under exit 0, another exit
status, or a failed run that wrote or changed anything (in its folder or among the inputs).

A case is generated from the seed alone (paths are placeholders such as ``<src>``, filled in
when it runs), so the same seed gives the same cases and the test can name each one.
"""

from __future__ import annotations

import hashlib
import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import time
import traceback
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = ROOT / "scripts"
ENV = "DemoGen/PickCube-v0"
HUGE = str(2**70)  # past int64: no count, seed or index of a command can be this
RELEASE = Path("/work/shared/demogen_real")  # the DemoGen release's demos (tests/test_demogen_import.py)
TINY_SETS = (  # tests/test_dp3.py's TINY: a DP3 small enough that 16 pairs train in a second
    "down_dims=[16, 32]",
    "encoder_channels=[16, 32]",
    "encoder_output_dim=16",
    "state_mlp_dims=[16]",
    "diffusion_step_embed_dim=16",
    "batch_size=16",
    "lr_warmup_steps=1",
)


def _release() -> Path | None:
    """The release's folder (``mug.zarr`` and its masks), where this machine has it."""
    places = [Path(os.environ["DEMOGEN_REAL_DATA"])] if os.environ.get("DEMOGEN_REAL_DATA") else []
    places += [ROOT.parent / "shared" / "demogen_real", RELEASE]
    return next((p for p in places if (p / "mug.zarr").is_dir() and (p / "sam_mask" / "mug").is_dir()), None)


# ---------------------------------------------------------------------------------------------
# Cases and outcomes.


@dataclass(frozen=True)
class Case:
    """One fuzz case: a command and its arguments (placeholders unfilled), and what it must do.

    Attributes:
        battery: ``"cli"`` or ``"damage"``.
        id: a stable name (command, option, mutation), unique in its battery.
        command: a script name of :data:`~demogen_gym.cli.args.COMMANDS`, or ``"load"`` (the loader).
        argv: its arguments; ``<name>`` placeholders are filled in by :func:`fill`.
        must_fail: exit 0 is broken (an input no command may accept); otherwise exit 0 is clean.
        names: the error line must contain one of these (option, value, file).
        setup: files to create in the case's folder first: ``(kind, path, text)``, kind ``file`` or ``dir``.
        damage: for the damage battery, the damage's name (:data:`DAMAGES`) and the dataset it damages.
        seed: the damage's own seed (which chunk, which byte).
        known: why this case is a known failure (strict xfail in the test), or None.
    """

    battery: str
    id: str
    command: str
    argv: tuple[str, ...]
    must_fail: bool
    names: tuple[str, ...] = ()
    setup: tuple[tuple[str, str, str], ...] = ()
    damage: tuple[str, str] | None = None
    seed: int = 0
    known: str | None = None


@dataclass
class Outcome:
    """What a case did and its verdict."""

    case: Case
    verdict: str  # "clean", "broken" or "n/a" (a damage with no target in this dataset)
    reason: str
    status: int | None
    last_line: str
    seconds: float
    detail: str = ""  # what the damage did
    stderr_tail: str = ""  # a broken case's stderr, its end

    def describe(self) -> str:
        """One line: the case, the verdict's reason, the exit status and the last stderr line."""
        what = f" [{self.detail}]" if self.detail else ""
        return f"{self.case.id}{what}: {self.reason} (exit {self.status}; last line {self.last_line[:300]!r})"


# ---------------------------------------------------------------------------------------------
# The CLI battery: each command's options, what kind of value each takes, and the mutations of a kind.


@dataclass(frozen=True)
class Opt:
    """One option of a command.

    Attributes:
        flag: the option, e.g. ``--seed``.
        kind: what it takes (a key of :func:`mutations`).
        base: its values in the valid vector; None: not in it (a mutation adds it).
        required: the command refuses to run without it.
        needs: arguments it only matters with, added with it (``--report`` of visualize needs ``--generated``).
        drops: options the valid vector holds that it conflicts with (``--grid`` drops ``--episodes``).
        ok: labels of mutations that are valid for this option (exit 0 is clean for them).
        input: the command's input this output must never overwrite (for the output kinds).
    """

    flag: str
    kind: str
    base: tuple[str, ...] | None = None
    required: bool = False
    needs: tuple[str, ...] = ()
    drops: tuple[str, ...] = ()
    ok: frozenset[str] = frozenset()
    input: str = "<src>"


@dataclass(frozen=True)
class Mut:
    """A mutation: the option's new values (None: the option is dropped), and whether it must fail."""

    label: str
    values: tuple[str, ...] | None
    must_fail: bool = True
    names: tuple[str, ...] = ()
    setup: tuple[tuple[str, str, str], ...] = ()
    extra: tuple[str, ...] = ()  # arguments added with it


def _m(label: str, *values: str, ok: bool = False, names: Sequence[str] = (), **kw: object) -> Mut:
    return Mut(label, tuple(values), not ok, tuple(names), **kw)  # type: ignore[arg-type]


DEEP = "[" * 20_000 + "]" * 20_000  # past json's recursion limit, within one argument's 128 KiB
NUMBERS_BAD = [_m("text", "abc"), _m("empty", ""), _m("nan", "nan"), _m("inf", "inf")]
INTS_BAD = [*NUMBERS_BAD, _m("float", "1.5"), _m("sci", "1e3"), _m("hex", "0x10")]
FLOATS_BAD = [
    _m("text", "abc"),
    _m("empty", ""),
    _m("nan", "nan"),
    _m("inf", "inf"),
    _m("-inf", "-inf"),
    _m("overflow", "1e400"),
]


def _out_mutations(opt: Opt, suffix: str) -> list[Mut]:
    """An output: onto the command's input (with --overwrite too), into it, over what exists, beside a file."""
    keep = "kept by the fuzzer: a failed run must not touch it\n"
    onto = [
        _m("onto-input", opt.input, names=[opt.input]),
        _m("onto-input-overwrite", opt.input, names=[opt.input], extra=("--overwrite",)),
        _m("inside-input", f"{opt.input}/inner{suffix}", names=[opt.input]),
    ]
    return (onto if opt.input else []) + [  # collect has no input to overwrite
        _m("existing-file", f"<dir>/exists{suffix}", setup=(("file", f"<dir>/exists{suffix}", keep),)),
        _m("existing-dir", f"<dir>/exists_dir{suffix}", setup=(("file", f"<dir>/exists_dir{suffix}/keep.txt", keep),)),
        _m("parent-is-a-file", f"<txt>/x{suffix}", names=["<txt>"]),
        _m("missing-parent", f"<dir>/a/b/x{suffix}", ok=True),
        _m("empty", ""),
    ]


def mutations(opt: Opt) -> list[Mut]:
    """Every mutation of the option ``opt`` (its kind's, then the option's own valid labels marked ok)."""
    kind = opt.kind
    muts: list[Mut]
    if kind == "count":  # an amount of work: 2**70 cannot finish
        muts = [_m("zero", "0"), _m("negative", "-1"), _m("huge", HUGE), *INTS_BAD]
    elif kind == "every":  # an interval or a limit: huge is "never"
        muts = [_m("zero", "0"), _m("negative", "-1"), _m("huge", HUGE, ok=True), *INTS_BAD]
    elif kind == "index":
        muts = [_m("negative", "-1"), _m("past-end", "1"), _m("huge", HUGE), *INTS_BAD]
    elif kind == "int":
        muts = [_m("huge", HUGE), _m("negative-huge", "-" + HUGE), *INTS_BAD]
    elif kind == "seed":
        muts = [_m("negative", "-1"), _m("2**31", str(2**31)), _m("2**70", HUGE), *INTS_BAD]
    elif kind == "workers":  # only bad values: a valid --workers 2 starts a Ray cluster
        muts = [_m("zero", "0"), _m("negative", "-1"), _m("huge", HUGE), _m("text", "abc"), _m("empty", "")]
    elif kind == "pos-float":
        muts = [_m("zero", "0"), _m("negative", "-1"), *FLOATS_BAD]
    elif kind == "nonneg-float":
        muts = [_m("negative", "-1"), _m("zero", "0", ok=True), *FLOATS_BAD]
    elif kind == "fraction":
        muts = [_m("one", "1"), _m("negative", "-0.1"), _m("above", "1.5"), *FLOATS_BAD]
    elif kind == "floats":
        muts = [_m("nan", "nan"), _m("inf", "inf"), _m("text", "abc"), _m("empty", "")]
    elif kind.startswith("choice:"):
        first = kind.split(":", 1)[1].split(",")[0]
        muts = [_m("unknown", "bogus"), _m("empty", ""), _m("upper", first.upper())]
    elif kind == "text":
        muts = [_m("empty", "", ok=True), _m("long", "x" * 5000, ok=True), _m("unicode", "é\u202e☃", ok=True)]
    elif kind == "euler":
        muts = [_m("empty", ""), _m("bad-axes", "QQQ"), _m("four", "XYZX"), _m("two", "XY")]
    elif kind == "env":
        muts = [
            _m("unknown", "DemoGen/Nope-v0"),
            _m("no-namespace", "Nope-v0"),
            _m("empty", ""),
            _m("not-demogen", "CartPole-v1"),
            _m("lower-case", ENV.lower()),
        ]
    elif kind == "env-kwargs":
        k = ("num_points",)
        muts = [
            _m("bad-json", "{"),
            _m("empty", ""),
            _m("list", "[]"),
            _m("null", "null"),
            _m("string", '"x"'),
            _m("deep", DEEP, names=["--env-kwargs"]),
            _m("unknown-key", '{"bogus": 1}', names=["bogus"]),
            _m("negative", '{"num_points": -1}', names=k),
            _m("text-value", '{"num_points": "x"}', names=k),
            _m("fractional", '{"num_points": 1.5}', names=k),
            _m("overflow", '{"num_points": 1e400}', names=k),
            _m("nan", '{"num_points": NaN}', names=k),
            _m("huge", '{"num_points": ' + HUGE + "}", names=k),
            _m("camera-number", '{"camera": 5}', names=["camera"]),
            _m("ranges", '{"ranges": "bogus"}', names=["ranges", "bogus"]),
        ]
    elif kind == "set":
        muts = [
            _m("no-equals", "lr", names=["lr"]),
            _m("no-name", "=1"),
            _m("unknown", "no_such_field=1", names=["no_such_field"]),
            _m("lr-nan", "lr=NaN", names=["lr"]),
            _m("lr-overflow", "lr=1e400", names=["lr"]),
            _m("lr-negative", "lr=-1", names=["lr"]),
            _m("lr-text", "lr=abc", names=["lr"]),
            _m("batch-zero", "batch_size=0", names=["batch_size"]),
            _m("batch-float", "batch_size=2.5", names=["batch_size"]),
            _m("batch-huge", "batch_size=" + HUGE, names=["batch_size"]),
            _m("dims-empty", "down_dims=[]", names=["down_dims"]),
            _m("dims-zero", "down_dims=[0]", names=["down_dims"]),
            _m("dims-text", 'down_dims="x"', names=["down_dims"]),
            _m("horizon-zero", "horizon=0", names=["horizon"]),
            _m("obs-steps-negative", "n_obs_steps=-1", names=["n_obs_steps"]),
            _m("steps-zero", "num_inference_steps=0", names=["num_inference_steps"]),
            _m("deep", "lr=" + DEEP, names=["lr"]),
        ]
    elif kind == "device":
        muts = [_m("unknown", "bogus"), _m("empty", ""), _m("absent-cuda", "cuda:7"), _m("meta", "meta")]
        muts += [_m("negative-index", "cpu:-1")]
    elif kind == "policy":
        muts = [
            _m("missing-pt", "<dir>/none.pt"),
            _m("garbage-pt", "<bad_pt>"),
            _m("directory", "<plain_dir>"),
            _m("text-file", "<txt>"),
            _m("dataset", "<gen>"),
            _m("empty", ""),
            _m("sb3-missing", "sb3:PPO:<dir>/none.zip"),
            _m("sb3-unknown-algo", "sb3:BOGUS:<txt>"),
            _m("sb3-bare", "sb3:"),
            _m("no-module", "no_such_module:make"),
            _m("not-callable", "os:sep"),
            _m("wrong-factory", "json:loads"),
            # Another cloud size is allowed (a robustness probe): the loader warns, naming both settings.
            _m("ckpt-other-points", "<ckpt>", ok=True, extra=("--env-kwargs", '{"num_points": 64}')),
            _m("ckpt-other-env", "<ckpt>", extra=("--env", "DemoGen/StackCube-v0")),
        ]
    elif kind in ("dataset", "datasets"):
        muts = [
            _m("missing", "<dir>/missing.zarr"),
            _m("plain-dir", "<plain_dir>"),
            _m("text-file", "<txt>"),
            _m("file-named-zarr", "<file_zarr>"),
            _m("no-episodes", "<empty>"),
            _m("subgroup", "<src>/data", names=["<src>"]),
            _m("checkpoint", "<ckpt>"),
            _m("dev-null", "/dev/null"),
            _m("empty", ""),
            _m("trailing-slash", "<src>/", ok=True),
            _m("relative", "<rel_src>", ok=True),
            _m("other-dataset", "<gen>", ok=True),
        ]
    elif kind == "config":
        bad = {
            "unknown-key": ("bogus = 1\n", ["bogus"]),
            "nan-threshold": ("parse_threshold = nan\n", ["parse_threshold"]),
            "inf-threshold": ("parse_threshold = inf\n", ["parse_threshold"]),
            "huge-lag": (f"tracking_lag = {2**62}\n", ["tracking_lag"]),
            "obstacles-number": ("obstacles = 5\n", ["obstacles"]),
            "arm-missing": ('arm_model = "<dir>/none.json"\n', ["arm_model", "none.json"]),
            "bad-toml": ("parse_threshold = \n", ["cfg.toml"]),
        }
        muts = [
            _m(label, "<dir>/cfg.toml", names=["<dir>/cfg.toml", *names], setup=(("file", "<dir>/cfg.toml", text),))
            for label, (text, names) in bad.items()
        ]
        muts += [
            _m("missing", "<dir>/none.toml"),
            _m("directory", "<plain_dir>"),
            _m("text-suffix", "<txt>"),
            _m("json-list", "<list_json>"),
            _m("empty", "", ok=True),  # no config: the defaults
        ]
    elif kind in ("json-file", "report"):
        muts = [
            _m("missing", "<dir>/none.json"),
            _m("directory", "<plain_dir>"),
            _m("text-file", "<txt>"),
            _m("json-list", "<list_json>"),
            _m("empty", ""),
        ]
    elif kind == "dir-in":
        muts = [_m("missing", "<dir>/none"), _m("text-file", "<txt>"), _m("plain-dir", "<plain_dir>"), _m("empty", "")]
    elif kind == "release":
        muts = [
            _m("missing", "<dir>/none.zarr"),
            _m("text-file", "<txt>"),
            _m("plain-dir", "<plain_dir>"),
            _m("our-dataset", "<src>"),
            _m("empty", ""),
        ]
    elif kind == "matrix3":
        muts = [
            _m("bad-json", "{"),
            _m("list", "[]"),
            _m("object", '{"a": 1}'),
            _m("string", '"abc"'),
            _m("null", "null"),
            _m("2x2", "[[1, 0], [0, 1]]"),
            _m("nan", "[[NaN, 0, 0], [0, 1, 0], [0, 0, 1]]"),
            _m("deep", DEEP),
        ]
    elif kind == "resolution":
        muts = [
            _m("zero", "0", "0"),
            _m("negative", "-1", "128"),
            _m("text", "abc", "128"),
            _m("one-value", "128"),
            _m("huge", HUGE, "128"),
        ]
    elif kind == "objects":
        muts = [_m("unknown", "nope", "cup rack"), _m("three", "pink mug", "cup rack", "x"), _m("empty-name", "")]
    elif kind == "frames":
        muts = [
            _m("too-few", "0", "5"),
            _m("decreasing", "0", "39", "5", "46"),
            _m("negative", "-1", "5", "39", "46"),
            _m("past-end", "0", "5", "39", "9999"),
            _m("text", "abc"),
            _m("huge", "0", "5", "39", HUGE),
        ]
    elif kind == "flag":
        muts = [_m("given-a-value", "yes")]  # a store_true option followed by a word
    elif kind.startswith("out-"):
        suffix = {"out-dataset": ".zarr", "out-run": "", "out-png": ".png", "out-json": ".json"}[kind]
        muts = _out_mutations(opt, suffix)
        if kind == "out-png":
            muts.append(_m("wrong-suffix", "<dir>/picture.txt"))
    else:
        raise ValueError(f"no mutations for the kind {kind!r}")
    return [replace(m, must_fail=False) if m.label in opt.ok else m for m in muts]


SPECS: dict[str, tuple[Opt, ...]] = {
    "generate": (
        Opt("--source", "dataset", ("<src>",), True),
        Opt("--n", "count", ("2",)),
        Opt("--out", "out-dataset", ("<dir>/out.zarr",), True),
        Opt("--mode", "choice:grid,random"),
        Opt("--seed", "seed"),
        Opt("--config", "config"),
        Opt("--commit-every", "every"),
        Opt("--commit-seconds", "pos-float", ok=frozenset({"inf", "overflow"})),  # inf: commit by count only
        Opt("--perturb", "flag"),
        Opt("--workers", "workers"),
    ),
    "collect": (
        Opt("--env", "env", (ENV,), True),
        Opt("--episodes", "count", ("1",)),
        Opt("--seed", "seed", ("0",)),
        Opt("--out", "out-dataset", ("<dir>/out.zarr",), True, input=""),
        Opt("--max-tries", "every"),
        Opt("--env-kwargs", "env-kwargs"),
        Opt("--png", "out-png"),
    ),
    "validate": (
        Opt("--dataset", "dataset", ("<gen>",), True, ok=frozenset({"other-dataset"})),
        Opt("--episodes", "count", ("1",)),
        Opt("--chamfer-every", "every", ("0",), ok=frozenset({"zero"})),
        Opt("--report", "out-json", input="<gen>"),
        Opt("--keep-successful", "out-dataset", input="<gen>"),
        Opt("--workers", "workers"),
    ),
    "evaluate": (
        Opt("--env", "env", (ENV,), True),
        Opt("--policy", "policy", ("expert",), True),
        Opt("--episodes", "count", ("1",)),
        Opt("--max-episode-steps", "every", ("5",)),
        Opt("--no-progress", "flag", ()),
        Opt("--grid", "count", drops=("--episodes",)),
        Opt("--seed", "seed"),
        Opt("--hold-out", "datasets", ok=frozenset({"no-episodes"})),
        Opt("--hold-out-radius", "nonneg-float", needs=("--hold-out", "<src>")),
        Opt("--report", "out-json", input="<src>", needs=("--hold-out", "<src>")),
        Opt("--heatmap", "out-png", input="<src>", needs=("--hold-out", "<src>")),
        Opt("--env-kwargs", "env-kwargs"),
        Opt("--device", "device"),
        Opt("--yaw-offsets", "floats"),
        Opt("--disturb", "count"),
        Opt("--disturb-radius", "nonneg-float", needs=("--disturb", "1")),
        Opt("--obstacles", "json-file"),
        Opt("--workers", "workers"),
    ),
    "train": (
        Opt("--dataset", "dataset", ("<gen>",), True),
        Opt("--out", "out-run", ("<dir>/run",), True, input="<gen>"),
        Opt("--obs-action-pairs", "count", ("16",)),
        Opt("--device", "device", ("cpu",)),
        Opt("--no-progress", "flag", ()),
        Opt("--set", "set", tuple(TINY_SETS)),
        Opt("--config", "choice:cpu,paper"),
        Opt("--seed", "seed"),
        Opt("--checkpoint-every", "every"),
        Opt("--val-fraction", "fraction"),
    ),
    "visualize": (
        Opt("--dataset", "dataset", ("<src>",), True),
        Opt("--out", "out-png", ("<dir>/v.png",), True),
        Opt("--episode", "index"),
        Opt("--frames", "count"),
        Opt("--generated", "dataset"),
        Opt("--report", "report", needs=("--generated", "<gen>"), ok=frozenset({"empty"})),  # "": no report
    ),
    "export": (
        Opt("--dataset", "dataset", ("<gen>",), True, ok=frozenset({"no-episodes"})),
        Opt("--format", "choice:dp3,lerobot,minari,robomimic", ("dp3",), True),
        Opt("--out", "out-dataset", ("<dir>/out.zarr",), True, input="<gen>"),
        Opt("--fps", "pos-float", needs=("--format", "lerobot")),
        Opt("--task", "text", needs=("--format", "lerobot")),
        Opt("--point-cloud-feature", "choice:observation.point_cloud,observation.environment_state"),
        Opt("--author", "text", needs=("--format", "minari", "--out", "fuzz/out-v0")),
        Opt("--code-permalink", "text", needs=("--format", "minari", "--out", "fuzz/out-v0")),
    ),
    "identify_arm": (
        Opt("--source", "dataset", ("<src>",), True),
        Opt("--out", "out-json", ("<dir>/arm.json",), True),
        Opt("--n", "count", ("2",)),
        Opt("--seed", "seed"),
        Opt("--taps", "count"),
        Opt("--no-source-residual", "flag"),
    ),
    "import_demogen": (
        Opt("--source", "release", ("<release>",), True),
        Opt("--masks", "dir-in", ("<masks>",), True),
        Opt("--objects", "objects", ("pink mug", "cup rack"), True),
        Opt("--parsing-frames", "frames", ("0", "5", "39", "46"), True),
        Opt("--out", "out-dataset", ("<dir>/out.zarr",), True, input="<release>"),
        Opt("--generation-range", "pos-float"),
        Opt("--actions", "choice:auto,delta,absolute"),
        Opt("--action-shift", "int"),
        Opt("--alignment-tolerance", "pos-float"),
        Opt("--euler-order", "euler"),
        Opt("--intrinsics", "matrix3"),
        Opt("--extrinsics", "matrix3"),
        Opt("--resolution", "resolution"),
    ),
}
"""Every command's options: its valid vector (the options with a ``base``) and what each takes."""


def _argv(opts: Sequence[Opt], changed: Opt | None = None, values: tuple[str, ...] | None = None) -> list[str]:
    """The valid vector, with ``changed`` given ``values`` (None: dropped), appended if it is not in it."""
    argv: list[str] = []
    drops = set(changed.drops) if changed is not None and values is not None else set()
    for opt in opts:
        vals = opt.base
        if opt is changed:
            continue
        if vals is None or opt.flag in drops:
            continue
        if opt.kind == "set":  # an append option: one --set per value
            for v in vals:
                argv += [opt.flag, v]
        else:
            argv += [opt.flag, *vals]
    if changed is not None and values is not None:
        argv += [*changed.needs, changed.flag, *values]
    return argv


def _case_names(opt: Opt, mut: Mut) -> tuple[str, ...]:
    values = mut.values or ()
    names = [opt.flag, *mut.names]
    for v in values:
        if v and v != DEEP and len(v) < 200:
            names.append(v)
            if "/" in v:
                names.append(Path(v).name)
    return tuple(dict.fromkeys(n for n in names if n))


def all_cli_cases() -> dict[str, list[Case]]:
    """Every CLI case of every command, in a fixed order (the seed only picks among them)."""
    out: dict[str, list[Case]] = {}
    for command, opts in SPECS.items():
        cases: list[Case] = []

        def add(label: str, argv: list[str], must_fail: bool, names: Iterable[str], **kw: object) -> None:
            cases.append(Case("cli", f"{command}:{label}", command, tuple(argv), must_fail, tuple(names), **kw))  # noqa: B023

        base = _argv(opts)
        for opt in opts:
            for mut in mutations(opt):
                if mut.values is None:
                    continue
                argv = _argv(opts, opt, mut.values) + list(mut.extra)
                if opt.kind == "set":  # the valid --set values stay, the bad one is added
                    argv = base + [opt.flag, *mut.values]
                add(f"{opt.flag}={mut.label}", argv, mut.must_fail, _case_names(opt, mut), setup=mut.setup)
            if opt.required:
                add(f"{opt.flag}=dropped", _argv(opts, opt, None), True, (opt.flag,))
            elif opt.kind != "flag":
                add(f"{opt.flag}=no-value", _argv(opts, opt, ()), True, (opt.flag,))
        add("unknown-flag", [*base, "--no-such-flag"], True, ("--no-such-flag",))
        add("unknown-flag-with-value", [*base, "--no-such-flag", "1"], True, ("--no-such-flag",))
        add("stray-word", [*base, "stray"], True, ("stray",))
        add("no-arguments", [], True, ("required",))
        add("help", [*base, "--help"], False, ())
        out[command] = cases
    return out


def cli_cases(seed: int, per_command: int | None) -> list[Case]:
    """``per_command`` CLI cases of each command (all: None), drawn with ``seed`` from :func:`all_cli_cases`."""
    rng = random.Random(seed)
    picked: list[Case] = []
    for _, cases in sorted(all_cli_cases().items()):
        if per_command is None or per_command >= len(cases):
            picked += cases
        else:
            picked += sorted(rng.sample(cases, per_command), key=cases.index)
    return [replace(c, known=KNOWN_CLI.get(c.id)) for c in picked]


KNOWN_CLI: dict[str, str] = {}
"""CLI cases that are broken and left so (with why): the test marks each a strict xfail."""


# ---------------------------------------------------------------------------------------------
# The damage battery.


class NotApplicable(Exception):
    """The damage has no target in this dataset (e.g. no array with two full chunks)."""


def _arrays(path: Path) -> dict[str, dict]:
    """``key -> .zarray`` of every array of the dataset."""
    return {f.parent.relative_to(path).as_posix(): json.loads(f.read_text()) for f in sorted(path.rglob(".zarray"))}


def _chunk_files(path: Path, key: str | None = None) -> list[Path]:
    keys = [key] if key else list(_arrays(path))
    return [f for k in keys for f in sorted((path / k).iterdir()) if f.is_file() and not f.name.startswith(".")]


def _full_chunks(path: Path, key: str) -> list[Path]:
    """The chunk files of ``key`` whose every row lies inside the array (no padding past its end)."""
    meta = _arrays(path)[key]
    rows, step = meta["shape"][0], meta["chunks"][0]
    return [f for f in _chunk_files(path, key) if (int(f.name.split(".")[0]) + 1) * step <= rows]


def _pick(rng: random.Random, items: Sequence, what: str):  # noqa: ANN202
    if not items:
        raise NotApplicable(f"no {what}")
    return items[rng.randrange(len(items))]


def _rel(path: Path, f: Path) -> str:
    return f.relative_to(path).as_posix()


def _chunk_truncated(path: Path, rng: random.Random, other: Path) -> str:
    f = _pick(rng, _chunk_files(path), "chunk")
    raw = f.read_bytes()
    n = rng.randrange(len(raw))
    f.write_bytes(raw[:n])
    return f"{_rel(path, f)} cut to {n} of {len(raw)} bytes"


def _chunk_deleted(path: Path, rng: random.Random, other: Path) -> str:
    f = _pick(rng, _chunk_files(path), "chunk")
    f.unlink()
    return f"{_rel(path, f)} deleted"


def _chunk_garbled(path: Path, rng: random.Random, other: Path) -> str:
    f = _pick(rng, _chunk_files(path), "chunk")
    f.write_bytes(rng.randbytes(f.stat().st_size))
    return f"{_rel(path, f)} replaced by random bytes"


def _chunk_bit_flipped(path: Path, rng: random.Random, other: Path) -> str:
    f = _pick(rng, _chunk_files(path), "chunk")
    raw = bytearray(f.read_bytes())
    i, bit = rng.randrange(len(raw)), rng.randrange(8)
    raw[i] ^= 1 << bit
    f.write_bytes(bytes(raw))
    return f"{_rel(path, f)} bit {bit} of byte {i} flipped"


def _chunks_swapped(path: Path, rng: random.Random, other: Path) -> str:
    keys = [k for k in _arrays(path) if len(_full_chunks(path, k)) >= 2]
    key = _pick(rng, keys, "array with two full chunks")
    a, b = rng.sample(_full_chunks(path, key), 2)
    ra, rb = a.read_bytes(), b.read_bytes()
    a.write_bytes(rb)
    b.write_bytes(ra)
    return f"{key}: chunks {a.name} and {b.name} swapped"


def _transplant_pairs(path: Path, source: Path) -> list[tuple[str, str, Path]]:
    """``(from key, to key, chunk)``: chunks of ``source`` that decode as the same chunk of another array.

    Full chunks; and, between arrays of as many rows (proprio and actions: one partial chunk each in a
    small dataset), every chunk.
    """
    ours, theirs = _arrays(path), _arrays(source)
    pairs = []
    for to_key, meta in ours.items():
        for from_key, m in theirs.items():
            same = all(m[k] == meta[k] for k in ("chunks", "dtype", "filters", "compressor")) and (
                m["shape"][1:] == meta["shape"][1:]
            )
            if not same or (source == path and from_key == to_key):
                continue
            if m["shape"][0] == meta["shape"][0]:  # the same rows: every chunk, the last one padded alike
                here = {f.name for f in _chunk_files(path, to_key)}
                pairs += [(from_key, to_key, f) for f in _chunk_files(source, from_key) if f.name in here]
                continue
            full_here = {f.name for f in _full_chunks(path, to_key)}  # a full chunk replaces a full chunk
            pairs += [(from_key, to_key, f) for f in _full_chunks(source, from_key) if f.name in full_here]
    return pairs


def _chunk_transplanted(path: Path, rng: random.Random, other: Path) -> str:
    from_key, to_key, f = _pick(rng, _transplant_pairs(path, path), "two arrays alike")
    shutil.copyfile(f, path / to_key / f.name)
    return f"{to_key}/{f.name} replaced by the chunk of {from_key}"


def _chunk_from_other_dataset(path: Path, rng: random.Random, other: Path) -> str:
    pairs = [p for p in _transplant_pairs(path, other) if p[0] == p[1] and p[0].startswith("data/")]
    from_key, to_key, f = _pick(rng, pairs, "chunk shared with the other dataset")
    shutil.copyfile(f, path / to_key / f.name)
    return f"{to_key}/{f.name} replaced by the same chunk of {other.name}"


def _metadata_files(path: Path) -> list[Path]:
    """The zarr metadata files whose loss or damage matters (an array's empty .zattrs does not)."""
    files = sorted(path.rglob(".zarray")) + sorted(path.rglob(".zgroup")) + [path / ".zattrs"]
    return [f for f in files if f.exists()]


def _metadata_garbled(path: Path, rng: random.Random, other: Path) -> str:
    f = _pick(rng, _metadata_files(path), "metadata file")
    text = f.read_text()
    n = rng.randrange(max(len(text.rstrip()) - 1, 1))  # cut before its closing brace: never valid JSON
    f.write_text(text[:n])
    return f"{_rel(path, f)} cut to {n} characters"


def _metadata_deleted(path: Path, rng: random.Random, other: Path) -> str:
    f = _pick(rng, _metadata_files(path), "metadata file")
    f.unlink()
    return f"{_rel(path, f)} deleted"


def _edit_zarray(path: Path, rng: random.Random, edit: Callable[[dict, random.Random], str | None]) -> str:
    keys = list(_arrays(path))
    rng.shuffle(keys)
    for key in keys:
        f = path / key / ".zarray"
        meta = json.loads(f.read_text())
        what = edit(meta, rng)
        if what is not None:
            f.write_text(json.dumps(meta))
            return f"{key}/.zarray: {what}"
    raise NotApplicable("no array to edit")


def _dtype_changed(path: Path, rng: random.Random, other: Path) -> str:
    def edit(meta: dict, rng: random.Random) -> str | None:
        old = meta["dtype"]
        # Floats read as integers and integers as floats of the same size: every value changes.
        new = {"<f4": "<i4", "<f8": "<i8", "<i8": "<f8", "<i4": "<f4", "<i2": "<f2"}.get(old)
        if new is None:
            return None
        meta["dtype"] = new
        return f"dtype {old} -> {new}"

    return _edit_zarray(path, rng, edit)


def _shape_changed(path: Path, rng: random.Random, other: Path) -> str:
    def edit(meta: dict, rng: random.Random) -> str | None:
        old = list(meta["shape"])
        axis = rng.randrange(len(old))
        meta["shape"][axis] = old[axis] + rng.choice([-1, 1]) if old[axis] > 1 else old[axis] + 1
        if axis and len(meta["chunks"]) > axis:
            meta["chunks"][axis] = meta["shape"][axis]  # a trailing axis is one chunk wide
        return f"shape {old} -> {meta['shape']}"

    return _edit_zarray(path, rng, edit)


def _chunks_changed(path: Path, rng: random.Random, other: Path) -> str:
    def edit(meta: dict, rng: random.Random) -> str | None:
        old = list(meta["chunks"])
        meta["chunks"][0] = max(1, old[0] // 2)
        return f"chunks {old} -> {meta['chunks']}"

    return _edit_zarray(path, rng, edit)


def _filters_dropped(path: Path, rng: random.Random, other: Path) -> str:
    def edit(meta: dict, rng: random.Random) -> str | None:
        if not meta.get("filters"):
            return None
        meta["filters"] = None
        return "filters (blosc, fletcher32) dropped"

    return _edit_zarray(path, rng, edit)


def _write_values(path: Path, rng: random.Random, keys: Sequence[str], fn: Callable, what: str) -> str:
    """Edit one array through zarr (its chunks stay checksummed): ``fn(array copy, rng) -> description``."""
    import numpy as np
    import zarr

    group = zarr.open_group(str(path), mode="r+", zarr_format=2)
    present = [k for k in keys if k in group and group[k].size]
    key = _pick(rng, present, what)
    a = np.asarray(group[key][...]).copy()
    done = fn(a, rng)
    group[key][...] = a
    return f"{key}: {done}"


FLOAT_KEYS = (
    "data/action",
    "data/agent_pos",
    "data/point_cloud",
    "meta/initial_object_poses",
    "meta/target_object_poses",
    "meta/camera_intrinsics",
    "meta/camera_extrinsics",
)
POSE_KEYS = ("data/action", "data/agent_pos", "meta/initial_object_poses", "meta/target_object_poses")


def _nonfinite(value: float) -> Callable[[Path, random.Random, Path], str]:
    def damage(path: Path, rng: random.Random, other: Path) -> str:
        def fn(a, rng: random.Random) -> str:  # noqa: ANN001
            i = tuple(rng.randrange(n) for n in a.shape)
            a[i] = value
            return f"{value} at {list(i)}"

        return _write_values(path, rng, FLOAT_KEYS, fn, "float array")

    return damage


def _zero_quaternion(path: Path, rng: random.Random, other: Path) -> str:
    def fn(a, rng: random.Random) -> str:  # noqa: ANN001
        flat = a.reshape(-1, a.shape[-1])
        row = rng.randrange(len(flat))
        flat[row, 3:7] = 0
        return f"quaternion of row {row} zeroed"

    return _write_values(path, rng, POSE_KEYS, fn, "pose array")


def _labels_out_of_range(key: str) -> Callable[[Path, random.Random, Path], str]:
    def damage(path: Path, rng: random.Random, other: Path) -> str:
        def fn(a, rng: random.Random) -> str:  # noqa: ANN001
            value = rng.choice([-rng.randrange(1, 100), rng.randrange(2, 100)])  # objects are 1..K (K = 1 here)
            i = tuple(rng.randrange(n) for n in a.shape)
            a[i] = value
            return f"label {value} at {list(i)}"

        return _write_values(path, rng, (key,), fn, key)

    return damage


def _recreate(path: Path, rng: random.Random, keys: Sequence[str], fn: Callable, what: str) -> str:
    """Replace one array by ``fn(values, rng) -> (new values, description)`` (a plain zarr array)."""
    import numpy as np
    import zarr

    group = zarr.open_group(str(path), mode="r+", zarr_format=2)
    key = _pick(rng, [k for k in keys if k in group], what)
    a = np.asarray(group[key][...])
    new, done = fn(a, rng)
    parent, name = key.rsplit("/", 1)
    del group[key]
    group[parent].create_array(name, data=new)
    return f"{key}: {done}"


RETYPE_KEYS = (
    "data/action",
    "data/agent_pos",
    "data/point_cloud",
    "meta/episode_ends",
    "meta/first_frame_point_labels",
    "meta/episode_seeds",
    "meta/initial_object_poses",
    "data/point_labels",
    "meta/source_index",
)


def _array_retyped(path: Path, rng: random.Random, other: Path) -> str:
    import numpy as np

    def fn(a, rng: random.Random):  # noqa: ANN001, ANN202
        if np.issubdtype(a.dtype, np.floating):
            new = rng.choice([np.int32, np.int64, np.bool_])
        else:
            new = rng.choice([np.float32, np.float64])
        return a.astype(new), f"dtype {a.dtype} -> {np.dtype(new)}"

    return _recreate(path, rng, RETYPE_KEYS, fn, "array to retype")


def _array_reshaped(path: Path, rng: random.Random, other: Path) -> str:
    import numpy as np

    def fn(a, rng: random.Random):  # noqa: ANN001, ANN202
        if a.ndim >= 2 and rng.random() < 0.7:
            new = a[..., :-1] if a.shape[-1] > 1 else np.concatenate([a, a], axis=-1)
        else:
            new = a[..., None]
        return new, f"shape {list(a.shape)} -> {list(new.shape)}"

    return _recreate(path, rng, RETYPE_KEYS, fn, "array to reshape")


def _rows_dropped(path: Path, rng: random.Random, other: Path) -> str:
    def fn(a, rng: random.Random):  # noqa: ANN001, ANN202
        return a[:-1], f"{len(a)} -> {len(a) - 1} rows"

    keys = ("data/action", "data/agent_pos", "data/point_cloud", "data/point_labels", "meta/initial_object_poses")
    return _recreate(path, rng, keys, fn, "array to shorten")


def _episode_ends_broken(path: Path, rng: random.Random, other: Path) -> str:
    def fn(a, rng: random.Random) -> str:  # noqa: ANN001
        old = a.tolist()
        how = rng.choice(["zero", "past-rows", "decreasing"])
        if how == "zero" or (how == "decreasing" and len(a) < 2):
            a[0] = 0
        elif how == "past-rows":
            a[-1] += rng.randrange(1, 1000)
        else:
            a[0], a[1] = a[1], a[0]
        return f"{old} -> {a.tolist()}"

    return _write_values(path, rng, ("meta/episode_ends",), fn, "episode ends")


ATTR_WRONG_TYPES: dict[str, list] = {
    "env_id": [5, None, ["DemoGen/PickCube-v0"]],
    "object_names": ["cube", [1], None, {"cube": 1}],
    "env_kwargs": [[], "x", 5],
    "camera_resolution": ["128", [128], [128.5, 128], [True, 128]],
    "episodes_tried": ["1", 1.5, True],
    "committed_episodes": ["1", 1.5, True, [1]],
    "demogen_format_version": ["1", 1.5, None, [1]],
    "action_layout": [5, "x", []],
    "agent_pos_layout": [5, "x", []],
    "parse_distance": ["x", [], {"a": 1}],
    "workspaces": [5, "x", [], {"generation": 5}],
}
ATTR_REGISTRY_VALUES: dict[str, list] = {
    "env_id": ["DemoGen/Nope-v0"],
    "env_kwargs": [{"bogus": 1}],
}
"""Attributes wrong only against the installed envs (an id not registered, keywords the env refuses): the
commands that make envs refuse them; the loader reads data alone (its layer knows no registry), so these
are not given to it."""
ATTR_BAD_VALUES: dict[str, list] = {
    "env_id": [""],
    "env_kwargs": [{"num_points": -1}, {"num_points": 7}],  # not the clouds' point count
    "object_names": [[], ["cube", "lid"]],
    "camera_resolution": [[-1, 128], [128, -5]],  # [0, 0] is valid: no camera (a LeRobot import without one)
    "episodes_tried": [-1],
    "committed_episodes": [-1, 99],
    "demogen_format_version": [999, -1],
    "action_layout": [{"name": "bogus", "parts": []}],
    "parse_distance": [-1.0, 0.0],
    "workspaces": [{"generation": [{"name": "cube"}]}],
}


def _edit_attr(table: dict[str, list]) -> Callable[[Path, random.Random, Path], str]:
    def damage(path: Path, rng: random.Random, other: Path) -> str:
        f = path / ".zattrs"
        attrs = json.loads(f.read_text())
        name = _pick(rng, sorted(n for n in table if n in attrs), "attribute")
        value = rng.choice(table[name])
        attrs[name] = value
        f.write_text(json.dumps(attrs))
        return f"root attribute {name!r} = {json.dumps(value)}"

    return damage


def _attr_deleted(path: Path, rng: random.Random, other: Path) -> str:
    f = path / ".zattrs"
    attrs = json.loads(f.read_text())
    name = rng.choice(["env_id", "object_names"])
    del attrs[name]
    f.write_text(json.dumps(attrs))
    return f"root attribute {name!r} deleted"


DAMAGES: dict[str, tuple[Callable[[Path, random.Random, Path], str], str | None]] = {
    "chunk-truncated": (_chunk_truncated, None),
    "chunk-deleted": (_chunk_deleted, None),
    "chunk-garbled": (_chunk_garbled, None),
    "chunk-bit-flipped": (_chunk_bit_flipped, None),
    "chunks-swapped": (_chunks_swapped, None),
    "chunk-transplanted": (_chunk_transplanted, None),
    "chunk-from-other-dataset": (_chunk_from_other_dataset, None),
    "metadata-garbled": (_metadata_garbled, None),
    "metadata-deleted": (_metadata_deleted, None),
    "dtype-edited": (_dtype_changed, None),
    "shape-edited": (_shape_changed, None),
    "chunks-edited": (_chunks_changed, None),
    "filters-dropped": (_filters_dropped, None),
    "nan-value": (_nonfinite(float("nan")), None),
    "inf-value": (_nonfinite(float("inf")), None),
    "zero-quaternion": (_zero_quaternion, None),
    "first-frame-labels-out-of-range": (_labels_out_of_range("meta/first_frame_point_labels"), None),
    "point-labels-out-of-range": (_labels_out_of_range("data/point_labels"), None),
    "array-retyped": (_array_retyped, None),
    "array-reshaped": (_array_reshaped, None),
    "rows-dropped": (_rows_dropped, None),
    "episode-ends-broken": (_episode_ends_broken, None),
    "attribute-wrong-type": (_edit_attr(ATTR_WRONG_TYPES), None),
    "attribute-bad-value": (_edit_attr(ATTR_BAD_VALUES), None),
    "attribute-unknown-to-the-envs": (_edit_attr(ATTR_REGISTRY_VALUES), None),
    "attribute-deleted": (_attr_deleted, None),
}
"""Every damage: ``name -> (apply(path, rng, other dataset) -> what it did, known-failure reason)``."""

REGISTRY_DAMAGES = ("attribute-unknown-to-the-envs",)
"""Damages that only a command knowing the installed envs can find (not given to the loader alone)."""

READERS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "load": ((), ("src", "gen")),
    "generate": (("--source", "<dmg>", "--n", "1", "--out", "<dir>/out.zarr"), ("src",)),
    "validate": (
        ("--dataset", "<dmg>", "--episodes", "1", "--chamfer-every", "0", "--report", "<dir>/r.json"),
        ("gen", "src"),
    ),
    "train": (
        ("--dataset", "<dmg>", "--out", "<dir>/run", "--obs-action-pairs", "16", "--device", "cpu", "--no-progress")
        + tuple(a for s in TINY_SETS for a in ("--set", s)),
        ("gen", "src"),
    ),
    "export": (("--dataset", "<dmg>", "--format", "dp3", "--out", "<dir>/out.zarr"), ("gen", "src")),
    "visualize": (("--dataset", "<dmg>", "--out", "<dir>/v.png"), ("src", "gen")),
}
"""What reads a damaged dataset: ``reader -> (arguments, the datasets it may be given)``."""


def damage_cases(seed: int, n: int | None, readers: Sequence[str] = tuple(READERS)) -> list[Case]:
    """``n`` damage cases (every damage x reader pair: None), drawn with ``seed``; each with its own damage seed."""
    rng = random.Random(seed)
    pairs = [(d, r) for d in DAMAGES for r in readers if not (r == "load" and d in REGISTRY_DAMAGES)]
    if n is not None and n < len(pairs):
        pairs = sorted(rng.sample(pairs, n), key=pairs.index)
    cases = []
    for damage, reader in pairs:
        argv, bases = READERS[reader]
        base = bases[rng.randrange(len(bases))]
        known = DAMAGES[damage][1]
        case_id = f"{damage}@{reader}"
        cases.append(
            Case(
                "damage",
                case_id,
                reader,
                argv,
                True,
                ("<dmg>",),
                damage=(damage, base),
                seed=rng.randrange(2**32),
                known=known,
            )
        )
    return cases


def load_cases(seed: int) -> list[Case]:
    """Every damage given to the loader alone: cheap (a forked child), so all of them in every run."""
    return damage_cases(seed, None, readers=("load",))


# ---------------------------------------------------------------------------------------------
# Inputs, running a case, and the verdict.


def _run_script(command: str, *args: str, cwd: Path | None = None) -> None:
    proc = subprocess.run(
        [sys.executable, str(SCRIPTS / f"{command}.py"), *args], capture_output=True, text=True, env=_env(cwd), cwd=cwd
    )
    if proc.returncode:
        raise RuntimeError(f"{command} {' '.join(args)} failed: {proc.stderr[-2000:]}")


def _env(case_dir: Path | None) -> dict[str, str]:
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "PYTHONPATH": str(ROOT)}
    env.pop("DEMOGEN_SIGINT_AT", None)
    if case_dir is not None:  # a Minari export writes under its datasets root: keep it in the case's folder
        env["MINARI_DATASETS_PATH"] = str(case_dir / "minari")
    return env


def build_inputs(tmp: Path, cases: Sequence[Case] | None = None) -> dict[str, Path]:
    """The cases' inputs, made once: a 1-episode source, 2 generated demos, files of other kinds, and (where
    a case names them) a tiny checkpoint, a validation report and a copy of the DemoGen release's mug demos.

    Args:
        tmp: a folder; the inputs go to ``tmp/inputs``.
        cases: the cases to be run (None: every input is made).

    Returns:
        ``placeholder -> path`` (``<src>``, ``<gen>``, ...); ``<release>`` and ``<masks>`` only where
        the release's demos are on this machine (import_demogen's cases need them).
    """
    text = None if cases is None else " ".join(a for c in cases for a in (*c.argv, *(t for s in c.setup for t in s)))

    def needed(placeholder: str) -> bool:
        return text is None or placeholder in text

    inputs = tmp / "inputs"
    inputs.mkdir(parents=True)
    src, gen, run, report = inputs / "src.zarr", inputs / "gen.zarr", inputs / "run", inputs / "report.json"
    _run_script("collect", "--env", ENV, "--episodes", "1", "--seed", "0", "--out", str(src))
    _run_script("generate", "--source", str(src), "--n", "2", "--seed", "0", "--out", str(gen))
    sets = [a for s in TINY_SETS for a in ("--set", s)]
    train = ("train", "--dataset", str(gen), "--out", str(run), "--obs-action-pairs", "16", "--device", "cpu", *sets)
    validate = ("validate", "--dataset", str(gen), "--chamfer-every", "0", "--report", str(report))
    jobs = [job for job, name in ((train, "<ckpt>"), (validate, "<report>")) if needed(name)]
    with ThreadPoolExecutor(2) as pool:  # independent: side by side
        for _ in pool.map(lambda job: _run_script(*job), jobs):
            pass
    from demogen_gym.data.dataset import DemoWriter, load_dataset

    empty = inputs / "empty.zarr"
    DemoWriter.create(empty, load_dataset(src).info).close()
    (inputs / "plain_dir").mkdir()
    (inputs / "notes.txt").write_text("not a dataset, not JSON\n")
    (inputs / "file.zarr").write_text("a file named like a dataset\n")
    (inputs / "garbage.pt").write_bytes(b"not a torch checkpoint")
    (inputs / "list.json").write_text("[1, 2]\n")
    paths = {
        "<src>": src,
        "<gen>": gen,
        "<empty>": empty,
        "<ckpt>": run / "ckpt.pt",
        "<report>": report,
        "<plain_dir>": inputs / "plain_dir",
        "<txt>": inputs / "notes.txt",
        "<file_zarr>": inputs / "file.zarr",
        "<bad_pt>": inputs / "garbage.pt",
        "<list_json>": inputs / "list.json",
    }
    release = _release()
    if release is not None and (needed("<release>") or needed("<masks>")):
        # A copy: an import that wrote over its --source would damage only the copy.
        shutil.copytree(release / "mug.zarr", inputs / "mug.zarr")
        shutil.copytree(release / "sam_mask" / "mug", inputs / "mug_masks")
        paths.update({"<release>": inputs / "mug.zarr", "<masks>": inputs / "mug_masks"})
    return paths


def fill(text: str, paths: dict[str, Path]) -> str:
    """``text`` with every ``<placeholder>`` of ``paths`` replaced by its path."""
    for key, value in paths.items():
        if key in text:
            text = text.replace(key, str(value))
    return text


def snapshot(path: Path) -> dict[str, str]:
    """Every file and folder under ``path``: a digest of each file's bytes, ``dir`` for each folder."""
    out: dict[str, str] = {}
    if not path.exists():
        return out
    for p in sorted(path.rglob("*")):
        rel = p.relative_to(path).as_posix()
        out[rel] = hashlib.sha1(p.read_bytes()).hexdigest() if p.is_file() and not p.is_symlink() else "dir"
    return out


def _changes(before: dict[str, str], after: dict[str, str]) -> list[str]:
    new = [f"{k} appeared" for k in after if k not in before]
    gone = [f"{k} vanished" for k in before if k not in after]
    edited = [f"{k} changed" for k in before if k in after and before[k] != after[k]]
    return new + gone + edited


_ERROR_LINE = re.compile(r"^(error: |\S+: error: )")


def last_line(stderr: str) -> str:
    """The last non-empty line of ``stderr`` (after a progress bar's last carriage return)."""
    lines = [line.rsplit("\r", 1)[-1].strip() for line in stderr.splitlines()]
    lines = [line for line in lines if line]
    return lines[-1] if lines else ""


def classify(
    case: Case, status: int | None, stderr: str, names: Sequence[str], changed: Sequence[str], timed_out: bool = False
) -> tuple[str, str]:
    """The verdict on a run: ``("clean" | "broken", why)``.

    Args:
        case: the case run.
        status: its exit status (negative: the signal that ended it; None: it did not end).
        stderr: what it printed on stderr.
        names: the case's names, filled in: the error line must hold one of them.
        changed: what it wrote or changed in its folder and among the inputs.
        timed_out: it ran past its timeout (and was killed).
    """
    line = last_line(stderr)
    if timed_out or status is None:
        return "broken", "timeout"
    if status < 0:
        return "broken", f"killed by {signal.Signals(-status).name}"
    if "Traceback (most recent call last)" in stderr:
        return "broken", "traceback"
    if status == 0:
        if case.must_fail:
            return "broken", "accepted (exit 0)" + ("" if not changed else f"; wrote {changed[0]}")
        if any(_ERROR_LINE.match(x.strip()) for x in stderr.splitlines()):
            return "broken", "exit 0 with an error on stderr"
        return "clean", "ran (valid)"
    if status not in (1, 2):
        return "broken", f"exit status {status}"
    if changed:
        return "broken", f"failed but wrote: {', '.join(changed[:3])}"
    if not line:
        return "broken", "failed without a message"
    if not _ERROR_LINE.match(line):
        return "broken", "last line is not an error line"
    if names and not any(n in line for n in names):
        return "broken", f"the error names none of {list(names)[:4]}"
    return "clean", "one error line"


def _damaged(case: Case, case_dir: Path, paths: dict[str, Path]) -> tuple[Path, str]:
    """The case's damaged copy of its dataset, and what was done to it."""
    assert case.damage is not None
    name, base = case.damage
    bases = [base] + [b for b in READERS[case.command][1] if b != base]
    for base in bases:  # the drawn dataset first; the reader's other one where it has no target
        target = case_dir / f"damaged_{base}.zarr"
        shutil.copytree(paths[f"<{base}>"], target)
        other = paths["<gen>" if base == "src" else "<src>"]
        try:
            return target, DAMAGES[name][0](target, random.Random(case.seed), other)
        except NotApplicable:
            shutil.rmtree(target)
            if base == bases[-1]:
                raise
    raise AssertionError("unreachable")


def _run_subprocess(argv: list[str], cwd: Path, timeout: float) -> tuple[int | None, str, bool]:
    """Run ``argv`` in its own session; past ``timeout`` its whole process group is killed."""
    proc = subprocess.Popen(
        argv, cwd=cwd, env=_env(cwd), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    try:
        _, err = proc.communicate(timeout=timeout)
        return proc.returncode, err, False
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        _, err = proc.communicate()
        return None, err, True


def _run_load(path: Path, timeout: float) -> tuple[int | None, str, bool]:
    """``check_dataset(load_dataset(path))`` in a forked child: (status, stderr-like text, timed out).

    A crash (a decoder's segfault) ends only the child; its alarm ends a hang.
    """
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child
        os.close(r)
        os.dup2(w, 2)  # what the loader prints (zarr's warnings) is its "stderr", as a script's would be
        os.dup2(os.open(os.devnull, os.O_WRONLY), 1)
        code, text = 0, ""
        try:
            signal.signal(signal.SIGALRM, signal.SIG_DFL)  # not pytest-timeout's handler: the alarm ends the child
            signal.alarm(max(1, int(timeout)))
            from demogen_gym.data.dataset import check_dataset, load_dataset
            from demogen_gym.exceptions import DemoGenError

            try:
                check_dataset(load_dataset(path))
            except DemoGenError as err:
                code, text = 1, "error: " + " ".join(str(err).split())
        except BaseException:
            code, text = 1, traceback.format_exc()
        os.write(w, text.encode()[:60_000])
        os._exit(code)
    os.close(w)
    data = b""
    while chunk := os.read(r, 65536):
        data += chunk
    os.close(r)
    status = os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1])
    if status == -signal.SIGALRM:
        return None, data.decode(errors="replace"), True
    return status, data.decode(errors="replace"), False


def run_case(case: Case, paths: dict[str, Path], work: Path, timeout: float = 120.0) -> Outcome:
    """Run one case in its own folder under ``work`` and judge it (:func:`classify`)."""
    t0 = time.perf_counter()
    case_dir = work / re.sub(r"[^\w.@=-]+", "_", case.id)[:120]
    case_dir.mkdir(parents=True)
    local = {**paths, "<dir>": case_dir, "<rel_src>": Path(os.path.relpath(paths["<src>"], case_dir))}
    detail = ""
    if case.damage is not None:
        try:
            dmg, detail = _damaged(case, case_dir, paths)
        except NotApplicable as err:
            return Outcome(case, "n/a", str(err), None, "", time.perf_counter() - t0)
        local["<dmg>"] = dmg
    needs = {p for p in ("<release>", "<masks>") if any(p in a for a in case.argv)}
    if needs - set(paths):
        return Outcome(case, "n/a", "the DemoGen release's demos are not on this machine", None, "", 0.0)
    for kind, rel, text in case.setup:
        p = Path(fill(rel, local))
        p.parent.mkdir(parents=True, exist_ok=True)
        if kind == "dir":
            p.mkdir(exist_ok=True)
        else:
            p.write_text(fill(text, local))
    inputs = paths["<src>"].parent
    before, inputs_before = snapshot(case_dir), snapshot(inputs)
    if case.command == "load":
        status, err, timed_out = _run_load(local["<dmg>"], timeout)
    else:
        argv = [sys.executable, str(SCRIPTS / f"{case.command}.py"), *(fill(a, local) for a in case.argv)]
        status, err, timed_out = _run_subprocess(argv, case_dir, timeout)
    changed = [] if status == 0 else _changes(before, snapshot(case_dir))
    changed += [f"input {c}" for c in _changes(inputs_before, snapshot(inputs))]
    names = [fill(n, local) for n in case.names]
    verdict, reason = classify(case, status, err, names, changed, timed_out)
    tail = err[-3000:] if verdict == "broken" else ""
    out = Outcome(case, verdict, reason, status, last_line(err), time.perf_counter() - t0, detail, tail)
    if verdict == "clean":
        shutil.rmtree(case_dir, ignore_errors=True)  # keep a broken case's folder to look at
    return out


def run_cases(
    cases: Sequence[Case], paths: dict[str, Path], work: Path, timeout: float = 120.0, workers: int = 2
) -> list[Outcome]:
    """Run every case: the loader's in this process's forked children first, then the scripts side by side."""
    loads = [c for c in cases if c.command == "load"]
    scripts = [c for c in cases if c.command != "load"]
    outcomes = {c.id + c.battery: run_case(c, paths, work, timeout) for c in loads}  # no threads alive at a fork
    with ThreadPoolExecutor(workers) as pool:
        for case, outcome in zip(scripts, pool.map(lambda c: run_case(c, paths, work, timeout), scripts), strict=True):
            outcomes[case.id + case.battery] = outcome
    return [outcomes[c.id + c.battery] for c in cases]


@dataclass
class Tally:
    """A battery's figures."""

    tried: int = 0
    clean: int = 0
    broken: list[Outcome] = field(default_factory=list)
    not_applicable: int = 0

    @classmethod
    def of(cls, outcomes: Iterable[Outcome]) -> Tally:
        """The figures of these outcomes (a case with no target is not counted as tried)."""
        t = cls()
        for o in outcomes:
            if o.verdict == "n/a":
                t.not_applicable += 1
                continue
            t.tried += 1
            t.clean += o.verdict == "clean"
            if o.verdict == "broken":
                t.broken.append(o)
        return t


KNOWN_DAMAGE: list[tuple[str, str, str]] = []
"""Damages that are broken and left so, by what they hit: ``(damage, regex on its detail, why)``."""


def known_damage(outcome: Outcome) -> str | None:
    """Why this damage case is a known failure (by the damage's target), or None."""
    if outcome.case.damage is None:
        return None
    for name, pattern, why in KNOWN_DAMAGE:
        if outcome.case.damage[0] == name and re.search(pattern, outcome.detail):
            return why
    return None
