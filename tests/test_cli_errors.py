"""Every CLI's bad inputs, table-driven: one line on stderr, the right exit status, nothing half-written.

Each row: which command, its arguments (``{src}``, ``{gen}``, ``{empty}``, ``{tmp}``, ``{ro}``
are filled in), the exit status, and a piece of the one stderr line. Disk-full and Ctrl-C
are injected (a failing zarr file write, a KeyboardInterrupt from inside the run).
"""

import errno
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import zarr.storage._local as zarr_local

from demogen_gym.cli import collect as collect_mod
from demogen_gym.cli import evaluate as evaluation
from demogen_gym.cli import generate as generate_cli
from demogen_gym.cli import train as training
from demogen_gym.cli import validate as validation
from demogen_gym.cli import visualize
from demogen_gym.cli.args import INTERRUPTED
from demogen_gym.data.dataset import DemoWriter, load_dataset
from demogen_gym.data.safe_io import OutputLock
from demogen_gym.experts.collect import collect
from demogen_gym.generation.pipeline import SingleArmGenerator
from tests.reliability_tools import same_dataset

ROOT = Path(__file__).parents[1]
MAINS = {
    "generate": generate_cli.main,
    "collect": collect_mod.main,
    "validate": validation.main,
    "train": training.main,
    "evaluate": evaluation.main,
    "visualize": visualize.main,
}


@pytest.fixture(scope="module")
def paths(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cli")
    src = tmp / "src.zarr"
    collect("DemoGen/PickCube-v0", episodes=1, seed=0, out=src, progress=False)
    gen = tmp / "gen.zarr"
    assert generate_cli.main(["--source", str(src), "--n", "2", "--out", str(gen)]) == 0
    empty = tmp / "empty.zarr"
    DemoWriter.create(empty, load_dataset(src).info).close()
    ro = tmp / "ro"
    ro.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=1m", "tmpfs", str(ro)], capture_output=True)
    yield {"src": src, "gen": gen, "empty": empty, "tmp": tmp, "ro": ro, "ro_ok": mounted.returncode == 0}
    if mounted.returncode == 0:
        subprocess.run(["umount", str(ro)], check=False)


def config(tmp, name, text):
    path = Path(tmp) / name
    path.write_text(text)
    return str(path)


BOX = "[obstacles]\nboxes = [{ low = [0, 0, 0] }]\n"
CASES = [
    # (id, command, args, exit status (3: an error line, status 2: evaluate's, an output onto an input), piece)
    ("gen-seed", "generate", "--source {src} --out {tmp}/a.zarr --seed -1", 2, "--seed must be non-negative, got -1"),
    ("gen-n", "generate", "--source {src} --out {tmp}/a.zarr --n 0", 2, "--n must be positive, got 0"),
    ("gen-commit", "generate", "--source {src} --out {tmp}/a.zarr --commit-every 0", 2, "--commit-every must be"),
    (
        "gen-lag",
        "generate",
        "--source {src} --out {tmp}/a.zarr --config cfg:lag.toml:tracking_lag = -2",
        1,
        "tracking_lag must be an integer in [0, 1000] (steps) or null, got -2",
    ),
    (
        "gen-motion",
        "generate",
        "--source {src} --out {tmp}/a.zarr --config cfg:m.toml:motion_length = 'fast'",
        1,
        "motion_length must be 'source' or 'speed', got 'fast'",
    ),
    (
        "gen-threshold",
        "generate",
        "--source {src} --out {tmp}/a.zarr --config cfg:t.toml:parse_threshold = 'big'",
        1,
        "parse_threshold must be a positive number (m) or a list of them, one per object, got 'big'",
    ),
    (
        "gen-box",
        "generate",
        "--source {src} --out {tmp}/a.zarr --config cfg:b.toml:" + BOX,
        1,
        "obstacles.boxes[0] must be a table with exactly 'low' and 'high'",
    ),
    (
        "gen-clearance",
        "generate",
        "--source {src} --out {tmp}/a.zarr --config cfg:c.toml:[obstacles]\nclearance = -1.0",
        1,
        "obstacles.clearance must be a non-negative number (m), got -1.0",
    ),
    (
        "gen-visibility",
        "generate",
        "--source {src} --out {tmp}/a.zarr --config cfg:v.toml:visibility = 'xray'",
        1,
        "visibility must be one of",
    ),
    (
        "gen-settle",
        "generate",
        "--source {src} --out {tmp}/a.zarr --config cfg:s.toml:settle_steps = -1",
        1,
        "settle_steps must be an integer in [0, 1000], got -1",
    ),
    (
        "gen-settle-huge",  # was a 119 GiB allocation's MemoryError traceback
        "generate",
        "--source {src} --out {tmp}/a.zarr --config cfg:s.toml:settle_steps = 1000000000",
        1,
        "settle_steps must be an integer in [0, 1000], got 1000000000",
    ),
    (
        "gen-threshold-count",  # was numpy's broadcast ValueError traceback
        "generate",
        "--source {src} --out {tmp}/a.zarr --config cfg:t.toml:parse_threshold = [0.05, 0.06]",
        1,
        "parse_threshold: 2 values [0.05, 0.06] for 1 object(s) ['cube']: give one distance (m) or one per object",
    ),
    (
        "gen-lead",
        "generate",
        "--source {src} --out {tmp}/a.zarr --config cfg:l.toml:skill_lead = 'auto'",
        1,
        "skill_lead must be 'lag' or an integer in [0, 1000], got 'auto'",
    ),
    ("gen-self", "generate", "--source {src} --out {src} --overwrite", 3, "would overwrite the input"),
    ("gen-self-alias", "generate", "--source {src} --out {tmp}/alias.zarr --overwrite", 3, "would overwrite the input"),
    ("gen-inside", "generate", "--source {src} --out {tmp} --overwrite", 3, "would overwrite the input"),
    ("gen-empty", "generate", "--source {empty} --out {tmp}/a.zarr", 1, "the source dataset has no episodes"),
    ("gen-ro", "generate", "--source {src} --out {ro}/a.zarr", 1, "{ro}/a.zarr.lock: Read-only file system"),
    ("col-episodes", "collect", "--env DemoGen/PickCube-v0 --out {tmp}/c.zarr --episodes 0", 2, "--episodes must be"),
    ("col-seed", "collect", "--env DemoGen/PickCube-v0 --out {tmp}/c.zarr --seed -3", 2, "--seed must be"),
    ("col-tries", "collect", "--env DemoGen/PickCube-v0 --out {tmp}/c.zarr --max-tries 0", 2, "--max-tries must be"),
    (
        "col-kwarg",
        "collect",
        '--env DemoGen/PickCube-v0 --out {tmp}/c.zarr --env-kwargs {{"bogus": 1}}',
        2,
        "--env-kwargs: DemoGen/PickCube-v0 takes no keyword 'bogus'; it takes ['camera', 'crop',",
    ),
    (
        "col-points",
        "collect",
        '--env DemoGen/PickCube-v0 --out {tmp}/c.zarr --env-kwargs {{"num_points": "x"}}',
        2,
        "num_points must be a positive integer, got 'x'",
    ),
    (
        "col-points-neg",
        "collect",
        '--env DemoGen/PickCube-v0 --out {tmp}/c.zarr --env-kwargs {{"num_points": -5}}',
        2,
        "num_points must be a positive integer, got -5",
    ),
    (
        "col-ranges",
        "collect",
        '--env DemoGen/PickCube-v0 --out {tmp}/c.zarr --env-kwargs {{"ranges": "bogus"}}',
        2,
        "workspace must be 'evaluation' or 'generation', got 'bogus'",
    ),
    (
        "col-seed-big",
        "collect",
        "--env DemoGen/PickCube-v0 --out {tmp}/c.zarr --seed 1180591620717411303424",
        2,
        "--seed must be at most 2147483647",
    ),
    (
        "col-png",
        "collect",
        "--env DemoGen/PickCube-v0 --out {tmp}/c.zarr --png {tmp}/p.txt",
        2,
        "the picture's name must end in one of",
    ),
    ("gen-seed-big", "generate", "--source {src} --out {tmp}/a.zarr --seed 4294967296", 2, "--seed must be at most"),
    ("col-ro", "collect", "--env DemoGen/PickCube-v0 --out {ro}/c.zarr", 1, "Read-only file system"),
    ("val-neg", "validate", "--dataset {gen} --episodes -1", 2, "--episodes must be positive, got -1"),
    ("val-past", "validate", "--dataset {gen} --episodes 5", 1, "episode 2 is past the end (the dataset has 2"),
    ("val-empty", "validate", "--dataset {empty}", 1, "the dataset has no episodes to validate"),
    ("val-keep-self", "validate", "--dataset {gen} --keep-successful {gen}", 3, "would overwrite the input"),
    ("val-report-self", "validate", "--dataset {gen} --report {gen}", 3, "would overwrite the input"),
    ("val-chamfer", "validate", "--dataset {gen} --chamfer-every -1", 2, "--chamfer-every must be non-negative"),
    ("train-pairs", "train", "--dataset {gen} --out {tmp}/run --obs-action-pairs 0", 2, "--obs-action-pairs must be"),
    ("train-empty", "train", "--dataset {empty} --out {tmp}/run --obs-action-pairs 64", 1, "no episodes to train on"),
    ("train-lr", "train", "--dataset {gen} --out {tmp}/run --set lr=abc", 2, "DP3Config.lr must be a finite number"),
    ("train-lr-neg", "train", "--dataset {gen} --out {tmp}/run --set lr=-1", 2, "DP3Config.lr must be positive"),
    ("train-lr-nan", "train", "--dataset {gen} --out {tmp}/run --set lr=nan", 2, "DP3Config.lr must be a finite"),
    ("train-batch", "train", "--dataset {gen} --out {tmp}/run --set batch_size=2.5", 2, "must be an integer"),
    ("train-device", "train", "--dataset {gen} --out {tmp}/run --device bogus", 2, "is not a torch device"),
    ("train-cuda", "train", "--dataset {gen} --out {tmp}/run --device cuda:7", 2, "CUDA device(s); use --device cpu"),
    ("train-val", "train", "--dataset {gen} --out {tmp}/run --val-fraction 1.5", 2, "--val-fraction must be in [0, 1)"),
    ("train-val-1", "train", "--dataset {gen} --out {tmp}/run --val-fraction 1.0", 2, "--val-fraction must be in"),
    ("train-val-neg", "train", "--dataset {gen} --out {tmp}/run --val-fraction -0.1", 2, "--val-fraction must be"),
    ("train-self", "train", "--dataset {gen} --out {gen} --obs-action-pairs 64", 3, "would overwrite the input"),
    ("train-ro", "train", "--dataset {gen} --out {ro}/run --obs-action-pairs 64", 1, "Read-only file system"),
    ("eval-episodes", "evaluate", "--env DemoGen/PickCube-v0 --policy expert --episodes 0", 2, "--episodes must be"),
    (
        "eval-ro",
        "evaluate",
        "--env DemoGen/PickCube-v0 --policy expert --episodes 1 --report {ro}/r.json",
        3,
        "Read-only file system",
    ),
    ("vis-past", "visualize", "--dataset {src} --episode 9 --out {tmp}/v.png", 1, "episode 9 out of range"),
    ("vis-neg", "visualize", "--dataset {src} --episode -1 --out {tmp}/v.png", 2, "--episode must be non-negative"),
    ("vis-frames", "visualize", "--dataset {src} --frames 0 --out {tmp}/v.png", 2, "--frames must be positive"),
    ("vis-self", "visualize", "--dataset {src} --out {src}", 3, "would overwrite the input"),
]


def build_argv(args, paths):
    argv = []
    for token in args.split(" --"):
        token = token if token.startswith("--") else "--" + token
        name, _, value = token.partition(" ")
        if value.startswith("cfg:"):  # a config file with this text (braces are TOML's, not placeholders)
            _, fname, text = value.split(":", 2)
            value = config(paths["tmp"], fname, text)
        else:
            value = value.format(**paths)
        argv += [name, value] if value else [name]
    return argv


@pytest.mark.parametrize(("command", "args", "status", "piece"), [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_and_changes_nothing(paths, capsys, command, args, status, piece):
    if "{ro}" in args and not paths["ro_ok"]:
        pytest.skip("cannot mount a read-only tmpfs here")
    alias = paths["tmp"] / "alias.zarr"
    if not alias.exists():
        alias.symlink_to(paths["src"])
    before = {k: load_dataset(paths[k]) for k in ("src", "gen")}
    if status == 2:  # argparse: SystemExit
        with pytest.raises(SystemExit) as stop:
            MAINS[command](build_argv(args, paths))
        code = stop.value.code
    else:
        code = MAINS[command](build_argv(args, paths))
    status, error_line = (2, True) if status == 3 else (status, status == 1)  # 3: evaluate's error lines exit 2
    err = capsys.readouterr().err
    assert code == status, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert piece.format(**paths) in lines[-1], err
    if error_line:
        assert lines[-1].startswith("error: ") and lines[-1].count("\n") == 0
        assert "Traceback" not in err
    for k, ds in before.items():
        assert not same_dataset(ds, load_dataset(paths[k])), k  # inputs untouched
    assert not (paths["tmp"] / "a.zarr").exists()


def test_disk_full_mid_run_is_one_line_after_the_bar_and_the_rerun_resumes(paths, capsys, monkeypatch):
    out = paths["tmp"] / "full.zarr"
    real, writes = zarr_local._put, []

    def filling_put(path, value, exclusive=False):
        if "point_cloud/" in str(path) and not path.name.startswith("."):
            writes.append(path)
            if len(writes) > 1:  # the disk fills during the second commit, named as zarr's temp file
                raise OSError(errno.ENOSPC, "No space left on device", f"{path}.{'ab' * 16}.partial")
        return real(path, value, exclusive)

    monkeypatch.setattr(zarr_local, "_put", filling_put)
    argv = ["--source", str(paths["src"]), "--n", "3", "--out", str(out)]
    assert generate_cli.main(argv) == 1
    err = capsys.readouterr().err
    last = err.splitlines()[-1]
    assert last.startswith("error: ") and last.endswith(": No space left on device"), err
    assert str(out) in last and ".partial" not in last
    monkeypatch.setattr(zarr_local, "_put", real)
    assert generate_cli.main(argv) == 0  # space again: the same command resumes
    ref = paths["tmp"] / "full_ref.zarr"
    assert generate_cli.main(["--source", str(paths["src"]), "--n", "3", "--out", str(ref)]) == 0
    a, b = load_dataset(out), load_dataset(ref)
    assert not [d for d in same_dataset(a, b) if not d.startswith("attrs")]


def test_ctrl_c_says_rerun_and_exits_130_and_the_rerun_resumes(paths, capsys, monkeypatch):
    out = paths["tmp"] / "int.zarr"
    real = SingleArmGenerator.demos  # what generate.py draws the demos of a one-arm source from

    def interrupted(self, *a, **k):  # Ctrl-C while the second demo is being generated
        for n, demo in enumerate(real(self, *a, **k)):
            if n == 1:
                raise KeyboardInterrupt
            yield demo

    monkeypatch.setattr(SingleArmGenerator, "demos", interrupted)
    argv = ["--source", str(paths["src"]), "--n", "3", "--out", str(out)]
    assert generate_cli.main(argv) == 130
    assert capsys.readouterr().err.splitlines()[-1] == INTERRUPTED
    assert load_dataset(out).num_episodes == 1
    monkeypatch.setattr(SingleArmGenerator, "demos", real)
    assert generate_cli.main(argv) == 0
    assert "3 episodes (2 written now)" in capsys.readouterr().out


def test_a_second_generate_on_the_same_out_stops_naming_the_first(paths, capsys):
    out = paths["tmp"] / "locked.zarr"
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys,time\nfrom demogen_gym.data.safe_io import OutputLock\n"
            "l = OutputLock(sys.argv[1]).acquire(); print('ok', flush=True); time.sleep(60)",
            str(out),
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "ok"
        assert generate_cli.main(["--source", str(paths["src"]), "--n", "2", "--out", str(out)]) == 1
        err = capsys.readouterr().err.strip().splitlines()[-1]
        assert f"being written by another writer (pid {holder.pid}" in err
        assert not out.exists()
    finally:
        holder.kill()
        holder.wait()
    assert generate_cli.main(["--source", str(paths["src"]), "--n", "2", "--out", str(out)]) == 0


def test_same_file_by_two_names_is_refused_for_a_report(paths, capsys, tmp_path):
    rep = tmp_path / "r.json"
    rep.write_text(json.dumps({}))
    link = tmp_path / "hard.json"
    link.hardlink_to(rep)
    with pytest.raises(Exception, match="would overwrite the input"):
        from demogen_gym.data.safe_io import refuse_self_overwrite

        refuse_self_overwrite(link, [rep])
    assert OutputLock(tmp_path / "x").acquire().held
    shutil.rmtree(tmp_path)
