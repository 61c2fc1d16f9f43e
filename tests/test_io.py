"""afford_studio.io: atomic writes leave the old file or the new one, JSON of numpy types, the process lock."""

import json
import multiprocessing as mp
import os
import time
from pathlib import Path

import numpy as np
import pytest

from afford_studio.io import FileLock, LockTimeout, atomic_folder, atomic_write_bytes, atomic_write_json, to_jsonable


def test_atomic_write_keeps_old_file_on_error(tmp_path):
    p = tmp_path / "a.json"
    atomic_write_json(p, {"x": np.arange(3), "y": np.float32(1.5), "b": np.bool_(True)})
    assert json.loads(p.read_text()) == {"x": [0, 1, 2], "y": 1.5, "b": True}
    with pytest.raises(TypeError):
        atomic_write_json(p, {"bad": object()})
    assert json.loads(p.read_text())["x"] == [0, 1, 2]
    assert [f.name for f in tmp_path.iterdir()] == ["a.json"]  # no temp file left behind


def test_atomic_folder_replaces_whole_or_not_at_all(tmp_path):
    dst = tmp_path / "scene"
    with atomic_folder(dst) as tmp:
        (tmp / "one.txt").write_text("1")
    with pytest.raises(RuntimeError):
        with atomic_folder(dst) as tmp:
            (tmp / "two.txt").write_text("2")
            raise RuntimeError("crash mid-write")
    assert sorted(f.name for f in dst.iterdir()) == ["one.txt"]
    with atomic_folder(dst) as tmp:
        (tmp / "two.txt").write_text("2")
    assert sorted(f.name for f in dst.iterdir()) == ["two.txt"]
    assert sorted(f.name for f in tmp_path.iterdir()) == ["scene"]


def test_to_jsonable_is_plain():
    out = to_jsonable({"a": (np.int64(2), np.zeros(2)), 3: Path("x")})
    assert out == {"a": [2, [0.0, 0.0]], "3": "x"}


def _hold(path, seconds, ready):
    with FileLock(path):
        ready.set()
        time.sleep(seconds)


def test_file_lock_excludes_other_processes(tmp_path):
    lock = tmp_path / ".lock"
    ctx = mp.get_context("spawn")
    ready = ctx.Event()
    p = ctx.Process(target=_hold, args=(str(lock), 1.5, ready))
    p.start()
    assert ready.wait(30)
    with pytest.raises(LockTimeout, match=".lock"):
        FileLock(lock, timeout=0.2).acquire()
    p.join(30)
    with FileLock(lock, timeout=5) as held:
        with held:  # re-entrant within one object
            assert held.held
    assert not held.held
    atomic_write_bytes(tmp_path / "b", b"ok")
    assert os.path.exists(lock)
