"""Issue 37 items 2 and 7: no command writes over its own input, existing outputs need --overwrite, one lock per
resolved output, a resume checks its inputs' content, and Ctrl-C at any moment is one line and exit 130.

The input/output check runs in-process (``cli_args.command_main``: the script's entry without its
process), every collision spelling against every input of every command; the Ctrl-C moments run
the real scripts in subprocesses, Ctrl-C sent by the fault-injection hook (``DEMOGEN_SIGINT_AT``,
or a SIGINT at the k-th zarr file write) so that each moment is hit exactly.
"""

import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from demogen_gym.cli import generate as generate_cli
from demogen_gym.cli.args import COMMANDS, command_main
from demogen_gym.data.dataset import load_dataset
from demogen_gym.data.safe_io import SIGINT_AT, OutputLock, lock_path
from demogen_gym.experts.collect import collect
from demogen_gym.generation.pipeline import SingleArmGenerator
from tests.reliability_tools import same_dataset

ROOT = Path(__file__).parents[1]
ENV = "DemoGen/PickCube-v0"


@pytest.fixture(scope="module")
def io(tmp_path_factory):
    """Tiny inputs of every kind: datasets, a config naming an obstacles file and an arm model, a checkpoint,
    a report, a release folder and its masks."""
    tmp = tmp_path_factory.mktemp("io")

    def home(name):  # each input in its own folder: the "parent" spelling then names that input alone
        folder = tmp / f"in_{name.split('.')[0]}"
        folder.mkdir()
        return folder / name

    src = home("src.zarr")
    collect(ENV, episodes=1, seed=0, out=src, progress=False)
    other = home("other_src.zarr")
    collect(ENV, episodes=1, seed=1, out=other, progress=False)
    gen = home("gen.zarr")
    assert generate_cli.main(["--source", str(src), "--n", "1", "--out", str(gen)]) == 0
    obst = home("obst.json")
    obst.write_text(json.dumps([{"type": "box", "low": [2.0, 2.0, 0.0], "high": [2.1, 2.1, 0.1]}]))
    arm = home("arm.json")
    arm.write_text("{}")
    cfg = home("cfg.toml")
    cfg.write_text(f'arm_model = "{arm}"\n[obstacles]\nfile = "{obst}"\n')
    ckpt = home("ckpt.pt")
    ckpt.write_bytes(b"not really a checkpoint")
    report = home("report.json")
    report.write_text("{}")
    release, masks = home("release.zarr"), home("masks")
    (release / "data").mkdir(parents=True)
    (release / "data" / "state").write_bytes(b"state")
    (masks / "0").mkdir(parents=True)
    (masks / "0" / "a.jpg").write_bytes(b"jpg")
    return {
        "tmp": tmp,
        "src": src,
        "other": other,
        "gen": gen,
        "obst": obst,
        "arm": arm,
        "cfg": cfg,
        "ckpt": ckpt,
        "report": report,
        "release": release,
        "masks": masks,
    }


def tree_digest(path: Path) -> str:
    """Every file under ``path`` (or the file itself): names and bytes."""
    h = hashlib.sha256()
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    for f in files:
        h.update(str(f.relative_to(path) if f != path else f.name).encode())
        h.update(f.read_bytes())
    return h.hexdigest()


# (command, output option, input key, input option, the command's other arguments; {x} are io paths)
PAIRS = [
    ("generate", "--out", "src", "--source", "--source {src} --config {cfg} --n 1 --overwrite"),
    ("generate", "--out", "cfg", "--config", "--source {src} --config {cfg} --n 1 --overwrite"),
    ("generate", "--out", "obst", "--config's obstacles.file", "--source {src} --config {cfg} --n 1 --overwrite"),
    ("generate", "--out", "arm", "--config's arm_model", "--source {src} --config {cfg} --n 1 --overwrite"),
    ("validate", "--report", "gen", "--dataset", "--dataset {gen} --overwrite"),
    ("validate", "--keep-successful", "gen", "--dataset", "--dataset {gen} --overwrite"),
    ("evaluate", "--report", "ckpt", "--policy", "--env " + ENV + " --policy {ckpt} --obstacles {obst} --overwrite"),
    ("evaluate", "--report", "obst", "--obstacles", "--env " + ENV + " --policy {ckpt} --obstacles {obst} --overwrite"),
    ("evaluate", "--heatmap", "src", "--hold-out", "--env " + ENV + " --policy expert --hold-out {src} --overwrite"),
    ("evaluate", "--heatmap", "ckpt", "--policy", "--env " + ENV + " --policy {ckpt} --overwrite"),
    ("import_demogen", "--out", "release", "--source", "--source {release} --masks {masks} --overwrite"),
    ("import_demogen", "--out", "masks", "--masks", "--source {release} --masks {masks} --overwrite"),
    ("train", "--out", "gen", "--dataset", "--dataset {src} --dataset {gen} --obs-action-pairs 64"),
    ("visualize", "--out", "src", "--dataset", "--dataset {src} --generated {gen} --report {report} --overwrite"),
    ("visualize", "--out", "gen", "--generated", "--dataset {src} --generated {gen} --report {report} --overwrite"),
    ("visualize", "--out", "report", "--report", "--dataset {src} --generated {gen} --report {report} --overwrite"),
    ("identify_arm", "--out", "src", "--source", "--source {src} --overwrite"),
]
IMPORT_TAIL = ["--objects", "a", "--parsing-frames", "0", "1"]


def spellings(path: Path, tmp: Path, tag: str) -> dict[str, str]:
    """Every way of naming ``path`` (or its parent, or a path inside it) that must be refused."""
    link = tmp / f"link_{tag}"
    if not link.is_symlink():
        link.symlink_to(path)
    names = {
        "same": str(path),
        "trailing-slash": f"{path}/",
        "dotdot": f"{path.parent}/sub/../{path.name}",
        "symlink": str(link),
        "parent": str(path.parent),
        "child": str(path / "inner"),
    }
    if path.is_file():
        hard = tmp / f"hard_{tag}"
        if not hard.exists():
            os.link(path, hard)
        names["hard-link"] = str(hard)
    return names


def argv_of(args: str, io: dict) -> list[str]:
    return [part.format(**io) for part in args.split()]


def assert_one_error_line(capsys, code, *pieces):
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    for piece in pieces:
        assert piece in lines[0], (piece, err)
    assert "Traceback" not in err
    return lines[0]


def test_every_collision_spelling_of_every_input_is_refused_and_the_inputs_are_untouched(io, capsys):
    before = {k: tree_digest(io[k]) for k in io if k != "tmp"}
    entries = sorted(p.name for p in io["tmp"].iterdir())
    tried = 0
    for n, (command, out_option, key, in_option, args) in enumerate(PAIRS):
        for spelling, out in spellings(io[key], io["tmp"], f"{n}").items():
            argv = [*argv_of(args, io), out_option, out] + (IMPORT_TAIL if command == "import_demogen" else [])
            code = command_main(command, argv)
            line = assert_one_error_line(capsys, code, out_option, "would overwrite the input", in_option)
            assert str(io[key]) in line, (command, spelling, line)
            tried += 1
    assert tried == sum(len(spellings(io[k], io["tmp"], f"{n}")) for n, (_, _, k, _, _) in enumerate(PAIRS))
    assert tried >= 100
    assert {k: tree_digest(io[k]) for k in before} == before
    created = {p.name for p in io["tmp"].iterdir()} - set(entries)
    assert all(name.startswith(("link_", "hard_")) for name in created), created  # no output appeared


def test_an_output_hard_linked_to_a_file_inside_a_dataset_input_is_refused(io, tmp_path, capsys):
    attrs = io["src"] / ".zattrs"
    before = attrs.read_bytes()
    hard = tmp_path / "pic.png"
    os.link(attrs, hard)
    argv = ["--dataset", str(io["src"]), "--out", str(hard), "--overwrite"]
    assert_one_error_line(capsys, command_main("visualize", argv), "hard link to a file inside", str(io["src"]))
    assert attrs.read_bytes() == before


def test_outputs_of_one_command_may_not_collide(io, tmp_path, capsys):
    png = tmp_path / "c.zarr"
    for spelling, out in spellings(png, tmp_path, "png").items():
        if spelling in ("hard-link",):
            continue
        code = command_main("collect", ["--env", ENV, "--out", str(png), "--png", out])
        assert_one_error_line(capsys, code, "--png", "would overwrite the output --out")
    rep = tmp_path / "r.json"
    code = command_main("validate", ["--dataset", str(io["gen"]), "--report", str(rep), "--keep-successful", f"{rep}/"])
    assert_one_error_line(capsys, code, "--keep-successful", "would overwrite the output --report")
    code = command_main("evaluate", ["--env", ENV, "--policy", "expert", "--report", str(rep), "--heatmap", str(rep)])
    assert_one_error_line(capsys, code, "--heatmap", "would overwrite the output --report")
    assert not list(tmp_path.glob("*.json")) and not png.exists()


def test_the_generation_config_an_import_writes_is_an_output_too(io, tmp_path, capsys):
    out = tmp_path / "imp.zarr"
    toml = tmp_path / "imp.generate.toml"
    toml.write_text("# a config of someone else\n")
    argv = ["--source", str(io["release"]), "--masks", str(io["masks"]), "--out", str(out), *IMPORT_TAIL]
    assert_one_error_line(capsys, command_main("import_demogen", argv), str(toml), "already exists", "--overwrite")
    assert toml.read_text() == "# a config of someone else\n" and not out.exists()
    # the release itself named <stem>.generate.toml: the import would write over its own source
    release = tmp_path / "rel.generate.toml"
    shutil.copytree(io["release"], release)
    argv = ["--source", str(release), "--masks", str(io["masks"]), "--out", str(tmp_path / "rel.zarr"), *IMPORT_TAIL]
    assert_one_error_line(capsys, command_main("import_demogen", [*argv, "--overwrite"]), "would overwrite the input")


def test_an_existing_output_is_refused_without_overwrite_for_every_command(io, tmp_path, capsys):
    old_file = tmp_path / "old.json"
    old_file.write_text("old")
    dataset = tmp_path / "kept.zarr"
    shutil.copytree(io["gen"], dataset)
    run = tmp_path / "run"
    run.mkdir()
    (run / "train_log.json").write_text("{}")
    cases = {
        "validate --report": ("validate", ["--dataset", str(io["gen"]), "--report", str(old_file)]),
        "validate --keep-successful": ("validate", ["--dataset", str(io["gen"]), "--keep-successful", str(dataset)]),
        "evaluate --report": ("evaluate", ["--env", ENV, "--policy", "expert", "--report", str(old_file)]),
        "evaluate --heatmap": ("evaluate", ["--env", ENV, "--policy", "expert", "--heatmap", str(old_file)]),
        "visualize --out": ("visualize", ["--dataset", str(io["src"]), "--out", str(old_file)]),
        "identify_arm --out": ("identify_arm", ["--source", str(io["src"]), "--out", str(old_file)]),
        "collect --png": ("collect", ["--env", ENV, "--out", str(tmp_path / "c.zarr"), "--png", str(old_file)]),
        "import_demogen --out": (
            "import_demogen",
            ["--source", str(io["release"]), "--masks", str(io["masks"]), "--out", str(dataset), *IMPORT_TAIL],
        ),
        "train --out (a finished run)": ("train", ["--dataset", str(io["gen"]), "--out", str(run)]),
        "export --out": ("export", ["--dataset", str(io["gen"]), "--format", "robomimic", "--out", str(old_file)]),
    }
    before = {p: tree_digest(p) for p in (old_file, dataset, run)}
    for name, (command, argv) in cases.items():
        option = name.split()[1]
        assert_one_error_line(capsys, command_main(command, argv), option, "pass --overwrite")
    assert {p: tree_digest(p) for p in before} == before
    assert {name.split()[0] for name in cases} | {"generate"} == set(COMMANDS)  # generate resumes: below


def test_a_folder_that_is_not_of_the_output_kind_is_never_replaced_even_with_overwrite(io, tmp_path, capsys):
    notes = tmp_path / "notes"
    notes.mkdir()
    (notes / "todo.txt").write_text("my notes")
    src, gen = str(io["src"]), str(io["gen"])
    cases = [
        ("generate", ["--source", src, "--n", "1", "--out", str(notes), "--overwrite"], "not a dataset"),
        ("collect", ["--env", ENV, "--out", str(notes), "--overwrite"], "not a dataset"),
        ("validate", ["--dataset", gen, "--keep-successful", str(notes), "--overwrite"], "not a dataset"),
        ("validate", ["--dataset", gen, "--keep-successful", str(notes)], "not a dataset"),
        ("train", ["--dataset", gen, "--out", str(notes), "--overwrite"], "not a training run folder"),
        ("visualize", ["--dataset", src, "--out", str(notes), "--overwrite"], "is a folder, not a file"),
        (
            "import_demogen",
            ["--source", str(io["release"]), "--masks", str(io["masks"]), "--out", str(notes), "--overwrite"]
            + IMPORT_TAIL,
            "not a dataset",
        ),
    ]
    for command, argv, piece in cases:
        assert_one_error_line(capsys, command_main(command, argv), str(notes), piece, "even with --overwrite")
    assert sorted(p.name for p in notes.iterdir()) == ["todo.txt"] and (notes / "todo.txt").read_text() == "my notes"


def test_overwrite_replaces_an_output_that_is_of_its_kind(io, tmp_path, capsys):
    png = tmp_path / "v.png"
    png.write_bytes(b"old picture")
    assert command_main("visualize", ["--dataset", str(io["src"]), "--out", str(png), "--overwrite"]) == 0
    assert png.read_bytes()[:4] == b"\x89PNG"
    # generate resumes its own output without --overwrite (nothing to do: it is complete)
    assert command_main("generate", ["--source", str(io["src"]), "--n", "1", "--out", str(io["gen"])]) == 0
    assert "1 episodes (0 written now)" in capsys.readouterr().out


def test_a_second_writer_through_a_symlink_or_another_spelling_is_refused(io, tmp_path, capsys):
    real = tmp_path / "real.zarr"
    link = tmp_path / "link.zarr"
    link.symlink_to(real)
    assert lock_path(link) == lock_path(real) == lock_path(f"{tmp_path}/sub/../real.zarr/")
    with OutputLock(real), pytest.raises(Exception, match="being written by another writer"):
        OutputLock(link).acquire()
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys,time\nfrom demogen_gym.data.safe_io import OutputLock\n"
            "l = OutputLock(sys.argv[1]).acquire(); print('ok', flush=True); time.sleep(60)",
            str(real),
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "ok"
        code = command_main("generate", ["--source", str(io["src"]), "--n", "1", "--out", str(link)])
        err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
        assert code == 1 and len(err) == 1, err
        assert f"being written by another writer (pid {holder.pid}" in err[0]
        assert not real.exists() and link.is_symlink()
    finally:
        holder.kill()
        holder.wait()
    # the holder gone, the same command writes through the link
    assert command_main("generate", ["--source", str(io["src"]), "--n", "1", "--out", str(link)]) == 0
    assert load_dataset(real).num_episodes == 1 and not lock_path(real).exists()


def test_a_resume_whose_source_or_obstacles_file_changed_is_refused(io, tmp_path, capsys):
    src = tmp_path / "src.zarr"
    shutil.copytree(io["src"], src)
    obst = tmp_path / "obst.json"
    obst.write_text(io["obst"].read_text())
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'[obstacles]\nfile = "{obst}"\n')
    out = tmp_path / "gen.zarr"
    argv = ["--source", str(src), "--config", str(cfg), "--n", "2", "--out", str(out)]
    assert command_main("generate", argv) == 0
    capsys.readouterr()
    digest = tree_digest(out)
    # another demo at the same path
    shutil.rmtree(src)
    shutil.copytree(io["other"], src)
    assert command_main("generate", argv) == 1
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and f"its source {src} has changed since the run began" in err[-1], err
    # the same source again, another obstacle in the file
    shutil.rmtree(src)
    shutil.copytree(io["src"], src)
    obst.write_text(json.dumps([{"type": "box", "low": [2.0, -2.0, 0.0], "high": [2.1, -1.9, 0.1]}]))
    assert command_main("generate", argv) == 1
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and f"its obstacles file {obst} has changed" in err[-1], err
    assert tree_digest(out) == digest  # refused before anything was written
    obst.write_text(io["obst"].read_text())
    assert command_main("generate", argv) == 0  # both as they were: it resumes


def test_a_dataset_written_before_input_digests_resumes_to_the_same_data(io, tmp_path, capsys, monkeypatch):
    out, ref = tmp_path / "old.zarr", tmp_path / "ref.zarr"
    argv = ["--source", str(io["src"]), "--n", "3", "--commit-every", "1"]
    assert command_main("generate", [*argv, "--out", str(ref)]) == 0
    real = SingleArmGenerator.demos  # what generate.py draws the demos of a one-arm source from

    def interrupted(self, *a, **k):  # stopped after the first demo
        for n, demo in enumerate(real(self, *a, **k)):
            if n == 1:
                raise KeyboardInterrupt
            yield demo

    monkeypatch.setattr(SingleArmGenerator, "demos", interrupted)
    assert command_main("generate", [*argv, "--out", str(out)]) == 130
    assert capsys.readouterr().err.splitlines()[-1] == COMMANDS["generate"].interrupted
    monkeypatch.setattr(SingleArmGenerator, "demos", real)
    attrs_file = out / ".zattrs"
    attrs = json.loads(attrs_file.read_text())
    del attrs[generate_cli.ATTR_INPUT_DIGESTS]  # what a dataset written before this change holds
    attrs_file.write_text(json.dumps(attrs))
    assert command_main("generate", [*argv, "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "written before input digests were kept" in printed and "3 episodes (2 written now)" in printed
    a, b = load_dataset(out), load_dataset(ref)
    assert not [d for d in same_dataset(a, b) if not d.startswith("attrs")]
    assert np.array_equal(a.episode_ends, b.episode_ends)


# ---------------------------------------------------------------------------------------------
# Ctrl-C, in the real scripts


def run_script(name, args, env=None, timeout=120):
    return subprocess.run(
        [sys.executable, f"scripts/{name}.py", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, "MUJOCO_GL": "egl", **(env or {})},
    )


def assert_interrupted(done):
    lines = [line for line in done.stderr.splitlines() if line.strip() and "\r" not in line and "%|" not in line]
    assert done.returncode == 130, done.stderr
    assert len(lines) == 1 and lines[0].startswith("interrupted: "), done.stderr
    assert "Traceback" not in done.stderr and "KeyboardInterrupt" not in done.stderr


@pytest.mark.parametrize("moment", ["startup", "import", "parsed", "locked", "exit"])
def test_ctrl_c_at_each_moment_of_generate_is_one_line_and_exit_130(io, tmp_path, moment):
    out = tmp_path / "g.zarr"
    args = ["--source", str(io["src"]), "--n", "2", "--commit-every", "1", "--out", str(out)]
    assert_interrupted(run_script("generate", args, {SIGINT_AT: moment}))
    assert not lock_path(out).exists()
    if moment == "exit":  # the work was done
        assert load_dataset(out).num_episodes == 2
    else:  # as after a kill before the first commit: nothing there
        assert not out.exists()


SIGINT_AT_WRITE = """
import os, runpy, signal, sys, threading
import zarr.storage._local as local
k, script = int(sys.argv[1]), sys.argv[2]
real, count, guard = local._put, [0], threading.Lock()
def put(path, value, exclusive=False):
    with guard:
        count[0] += 1
        hit = count[0] == k
    try:
        return real(path, value, exclusive)
    finally:  # an exclusive write of an existing file raises (zarr expects that): the Ctrl-C comes all the same
        if hit:
            os.kill(os.getpid(), signal.SIGINT)
local._put = put
sys.argv = sys.argv[2:]
sys.path.insert(0, os.path.dirname(script))
runpy.run_path(script, run_name="__main__")
"""


@pytest.mark.parametrize("k", [10, 80])  # 111 writes: 19 before the output is published, 80 in a commit
def test_ctrl_c_at_a_file_write_of_generate_leaves_what_a_kill_leaves_and_the_rerun_completes(io, tmp_path, k):
    out, ref = tmp_path / "g.zarr", tmp_path / "ref.zarr"
    args = ["--source", str(io["src"]), "--n", "3", "--commit-every", "1"]
    assert generate_cli.main([*args, "--out", str(ref)]) == 0
    done = subprocess.run(
        [sys.executable, "-c", SIGINT_AT_WRITE, str(k), "scripts/generate.py", *args, "--out", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "MUJOCO_GL": "egl"},
    )
    assert_interrupted(done)
    if out.exists():  # the committed part is a dataset
        assert load_dataset(out, repair=True).num_episodes <= 3
    assert run_script("generate", [*args, "--out", str(out)]).returncode == 0
    assert not same_dataset(load_dataset(ref), load_dataset(out))


def other_commands(io, tmp):
    return {
        "collect": ["--env", ENV, "--out", str(tmp / "c.zarr")],
        "validate": ["--dataset", str(io["gen"]), "--keep-successful", str(tmp / "k.zarr"), "--chamfer-every", "0"],
        "evaluate": ["--env", ENV, "--policy", "expert", "--episodes", "1", "--report", str(tmp / "r.json")],
        "import_demogen": ["--source", str(io["release"]), "--masks", str(io["masks"]), "--out", str(tmp / "i.zarr")]
        + IMPORT_TAIL,
        "train": ["--dataset", str(io["gen"]), "--out", str(tmp / "run"), "--obs-action-pairs", "64"],
        "visualize": ["--dataset", str(io["src"]), "--out", str(tmp / "v.png")],
        "identify_arm": ["--source", str(io["src"]), "--out", str(tmp / "arm.json"), "--n", "1"],
    }


@pytest.mark.parametrize("moment", ["startup", "parsed"])
def test_ctrl_c_during_start_up_of_every_other_command_is_one_line_and_exit_130(io, tmp_path, moment):
    for name, args in other_commands(io, tmp_path).items():
        done = run_script(name, args, {SIGINT_AT: moment})
        assert_interrupted(done)
    assert not list(tmp_path.iterdir())  # nothing written by any of them


def test_ctrl_c_while_an_output_is_held_is_one_line_and_leaves_no_output(io, tmp_path):
    commands = other_commands(io, tmp_path)
    for name in ("collect", "validate", "train"):
        assert_interrupted(run_script(name, commands[name], {SIGINT_AT: "locked"}))
    assert not list(tmp_path.iterdir())


def test_a_closed_stdout_is_no_traceback(io, tmp_path):
    proc = subprocess.Popen(
        [sys.executable, "scripts/generate.py", "--source", str(io["src"]), "--n", "1", "--out", str(tmp_path / "g")],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "MUJOCO_GL": "egl"},
    )
    proc.stdout.close()  # the reader went away (``| head`` done)
    err = proc.stderr.read()
    assert proc.wait(timeout=120) in (0, 1), err
    assert "Traceback" not in err and "Exception ignored" not in err, err
