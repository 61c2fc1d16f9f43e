"""``eval-suite`` checks its whole plan before its first episode: every checkpoint and memory of every cell
that will run, its counts, its patterns, its output folder and the resume file. A bad one is one line,
exit 2, no episode run and nothing written."""

from __future__ import annotations

import json
import os
import struct

import pytest

from afford_studio.affordance.memory import AffordanceMemory
from afford_studio.cli import main
from tests.fuzz_util import snapshot
from tests.test_fuzz_checkpoint import make_run
from tests.test_memory import FakeEncoder, add


@pytest.fixture()
def suite_root(tmp_path, monkeypatch):
    """Checkpoints for the unified OpenDoor table (afforddp and dp3 rows) and its memory; episodes recorded,
    never run."""
    import afford_studio.eval.runner as runner

    from afford_studio.policy.config import tiny_config

    root = tmp_path / "runs"
    for v in ("afforddp", "dp3"):
        make_run(root / "unified" / "OpenDoor" / v, tiny_config(v))
    mem = AffordanceMemory(root / "unified" / "OpenDoor" / "memory")
    add(mem, 0, encoder=FakeEncoder())  # an OpenDoor entry
    ran = []
    monkeypatch.setattr(runner, "run_episodes", lambda *a, **k: ran.append(1) or [])
    return root, ran


def _args(root, out, *extra):
    return [str(a) for a in ["eval-suite", "--checkpoints", root, "--out", out, "--tables", "unified", "--tasks",
                             "OpenDoor", "--episodes", "1", "--render", "off", "--backend", "serial", "--no-progress",
                             *extra]]


def _refused(argv, capsys, message, top):
    before = snapshot(top)
    with pytest.raises(SystemExit) as ex:
        main(argv)
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert ex.value.code == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert message in lines[0], (message, lines[0])
    assert snapshot(top) == before
    return lines[0]


def _header_only(p):
    b = p.read_bytes()
    (n,) = struct.unpack("<Q", b[:8])
    p.write_bytes(b[: 8 + n])


def test_a_broken_checkpoint_of_a_later_row_is_refused_before_the_first_cell(suite_root, tmp_path, capsys):
    root, ran = suite_root
    bad = root / "unified" / "OpenDoor" / "dp3"
    _header_only(bad / "policy.safetensors")
    line = _refused(_args(root, tmp_path / "out", "--affordance", "gt"), capsys, "the file holds 0", tmp_path)
    assert str(bad) in line and ran == [] and not (tmp_path / "out").exists()


@pytest.mark.parametrize("case", ["index-fifo", "index-dev-zero", "other-task", "not-a-memory"])
def test_a_bad_memory_is_refused_before_the_first_cell(suite_root, tmp_path, capsys, case):
    root, ran = suite_root
    mem = root / "unified" / "OpenDoor" / "memory"
    idx = mem / "index.json"
    if case == "index-fifo":
        idx.unlink()
        os.mkfifo(idx)
        message = "index.json: is a FIFO, not a file"
    elif case == "index-dev-zero":
        idx.unlink()
        os.symlink("/dev/zero", idx)
        message = "index.json: is a device, not a file"
    elif case == "other-task":
        d = json.loads((mem / "entries" / "e000" / "entry.json").read_text())
        d["task"] = "PullDrawer"
        (mem / "entries" / "e000" / "entry.json").write_text(json.dumps(d))
        idx.unlink()  # (the index would be rebuilt from the entries: do it now, so the snapshot stays equal)
        AffordanceMemory(mem, create=False)
        message = "holds no entry of task OpenDoor (it has PullDrawer)"
    else:
        for p in sorted(mem.rglob("*"), reverse=True):
            p.rmdir() if p.is_dir() else p.unlink()
        (mem / "notes.txt").write_text("mine")
        message = "not an afford-studio memory"
    line = _refused(_args(root, tmp_path / "out", "--affordance", "transfer"), capsys, message, tmp_path)
    assert str(mem) in line and ran == []


@pytest.mark.parametrize("extra, message", [
    (["--episodes", "0"], "--episodes: must be an integer in [1,"),
    (["--workers", "0"], "--workers: must be an integer in [1,"),
    (["--max-steps", "-1"], "--max-steps: must be an integer in [0,"),
    (["--seed", "-5"], "--seed: must be an integer in [0,"),
    (["--pattern", "{root}/{nope}"], "--pattern: '{root}/{nope}' cannot be filled"),
    (["--memory", "{root}/{0}"], "--memory: '{root}/{0}' cannot be filled"),
    (["--tasks", "opendoor"], "--tasks: write the task as OpenDoor"),
])
def test_bad_options_are_refused_before_anything_is_written(suite_root, tmp_path, capsys, extra, message):
    root, ran = suite_root
    argv = _args(root, tmp_path / "out", "--affordance", "gt")
    if extra[0] == "--tasks":
        i = argv.index("--tasks")
        argv[i + 1] = extra[1]
        extra = []
    _refused(argv + extra, capsys, message, tmp_path)
    assert ran == [] and not (tmp_path / "out").exists()


@pytest.mark.parametrize("kind", ["garbage", "fifo", "bad-cell", "bad-episode"])
def test_a_bad_resume_file_is_refused(suite_root, tmp_path, capsys, kind):
    root, ran = suite_root
    out = tmp_path / "out"
    out.mkdir()
    sj = out / "suite.json"
    if kind == "fifo":
        os.mkfifo(sj)
        message = "suite.json: is a FIFO"
    elif kind == "garbage":
        sj.write_text("{not json")
        message = "suite.json: not valid JSON"
    elif kind == "bad-cell":
        sj.write_text(json.dumps({"cells": [{"id": 3}]}))
        message = "cell 0 is not an eval-suite cell; move it away or pass --no-resume"
    else:
        sj.write_text(json.dumps({"cells": [{"id": "x", "rate": {"n": 1, "errors": 0, "successes": 1},
                                             "episodes": [{"spec": {"nope": 1}}]}]}))
        message = "cell 0 is not an eval-suite cell"
    _refused(_args(root, out, "--affordance", "gt"), capsys, message, tmp_path)
    assert ran == []


def test_a_row_whose_checkpoint_is_another_network_is_refused_first(suite_root, tmp_path, capsys):
    from afford_studio.policy.config import tiny_config

    root, ran = suite_root
    make_run(root / "unified" / "OpenDoor" / "dp3", tiny_config("afforddp"))  # trained as AffordDP, filed as DP3
    _refused(_args(root, tmp_path / "out", "--affordance", "gt"), capsys,
             "--variant dp3 does not match the checkpoint's network (afforddp)", tmp_path)
    assert ran == [] and not (tmp_path / "out").exists()


def test_an_output_that_is_a_file_is_refused(suite_root, tmp_path, capsys):
    root, ran = suite_root
    (tmp_path / "out").write_text("mine")
    _refused(_args(root, tmp_path / "out", "--affordance", "gt"), capsys, "exists and is not a folder", tmp_path)
    assert (tmp_path / "out").read_text() == "mine" and ran == []


def test_good_inputs_pass_the_checks_and_run(suite_root, tmp_path, capsys):
    root, ran = suite_root
    main(_args(root, tmp_path / "out", "--affordance", "transfer"))
    assert len(ran) == 6  # afforddp and dp3, 3 splits each: every cell reached run_episodes
