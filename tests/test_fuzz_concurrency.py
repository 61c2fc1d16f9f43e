"""Concurrent writers of one memory, as real processes: 2 and 4 processes adding entries at once, 2 and 4
`memory build --append` at once, and two `afford-studio memory add` command lines at once, lose no entry;
`memory repair` afterwards has nothing to delete."""

from __future__ import annotations

import multiprocessing as mp
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from afford_studio.affordance.memory import AffordanceMemory
from tests.test_memory import FakeEncoder, small_scene, traj

ROOT = Path(__file__).resolve().parents[1]


def demo_store(path: Path, n: int = 3, seed: int = 0) -> Path:
    """A small replay store whose episodes carry valid scenes (K, mask) and in-bounds affordances."""
    from afford_studio.data.replay import Episode, ReplayWriter

    rng = np.random.default_rng(seed)
    w = ReplayWriter(path, n_points=16)
    for i in range(n):
        sc = small_scene(seed * 100 + i)
        c = np.array([0.0, 0.0, 0.95]) + 0.01 * i
        w.append(Episode(
            point_cloud=rng.random((4, 16, 3)).astype(np.float32), state=np.zeros((4, 16), np.float32),
            action=np.zeros((4, 9), np.float32), contact=c.astype(np.float32),
            trajectory=traj(c).astype(np.float32),
            scene={"color": sc.color, "depth": sc.depth, "mask": sc.mask, "K": sc.K, "cam_to_world": sc.cam_to_world,
                   "meta": {}},
            info={"task": "OpenDoor", "category": "cabinet", "seed": seed * 100 + i, "split": "seen_instance",
                  "part": "door_0", "level": "easy", "object_id": f"cabinet-{seed}-{i}", "noise_seed": i, "attempt": i}))
    return path


def _adder(out: str, writer: int, n: int, go) -> None:
    go.wait()
    mem = AffordanceMemory(out)
    for k in range(n):
        c = np.array([0.5, 0.0, 0.4]) + 0.01 * k
        mem.add("OpenDoor", c, traj(c), small_scene(writer * 10 + k), entry_id=f"w{writer}-{k}", encoder=FakeEncoder())


def _builder(data: str, out: str, go) -> None:
    import afford_studio.perception.features as feats

    feats.make_global_encoder = lambda spec=None: FakeEncoder()  # this child only
    from afford_studio.affordance.commands import build_memory_from_demos

    go.wait()
    n, problems = build_memory_from_demos([Path(data)], Path(out), append=True, progress=False)
    assert n == 3 and not problems, problems


def _run_all(target, args_list) -> None:
    ctx = mp.get_context("fork")
    go = ctx.Event()
    procs = [ctx.Process(target=target, args=(*a, go)) for a in args_list]
    for p in procs:
        p.start()
    go.set()
    for p in procs:
        p.join(120)
    assert all(p.exitcode == 0 for p in procs), [p.exitcode for p in procs]


@pytest.mark.parametrize("writers", [2, 4])
def test_concurrent_adds_lose_no_entry(tmp_path, writers):
    out = tmp_path / "m"
    mem = AffordanceMemory(out)
    c = np.array([0.5, 0.0, 0.4])
    mem.add("OpenDoor", c, traj(c), small_scene(99), entry_id="base", encoder=FakeEncoder())
    _run_all(_adder, [(str(out), w, 3) for w in range(writers)])
    m = AffordanceMemory(out, create=False)
    want = {"base"} | {f"w{w}-{k}" for w in range(writers) for k in range(3)}
    assert {e.id for e in m} == want and not m.skipped
    assert m.repair() == []  # nothing uncommitted, nothing to delete
    assert {e.id for e in AffordanceMemory(out, create=False)} == want


@pytest.mark.parametrize("writers", [2, 4])
def test_concurrent_build_append_loses_no_entry(tmp_path, writers):
    stores = [demo_store(tmp_path / f"demos{w}.zarr", seed=w) for w in range(writers)]
    out = tmp_path / "m"
    _run_all(_builder, [(str(s), str(out)) for s in stores])
    m = AffordanceMemory(out, create=False)
    assert len(m) == 3 * writers and not m.skipped
    assert m.repair() == []
    ids, Z = m.features(FakeEncoder())
    assert len(ids) == 3 * writers and np.all(np.isfinite(Z))


def test_two_memory_add_command_lines_at_once(tmp_path):
    from afford_studio.perception.rgbd import save_scene

    out = tmp_path / "m"
    scenes = []
    for i in range(2):
        sc = small_scene(i)
        c = [0.5, 0.0, 0.4]
        sc.meta = {"contact": c, "trajectory": traj(c).tolist()}
        scenes.append(save_scene(sc, tmp_path / f"scene{i}"))
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    procs = [subprocess.Popen([sys.executable, "-m", "afford_studio.cli", "memory", "add", "--scene", str(s),
                               "--task", "OpenDoor", "--out", str(out), "--entry", f"cli-{x}"],
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for s, x in zip(scenes, "xy")]
    outs = [p.communicate(timeout=300) for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    m = AffordanceMemory(out, create=False)
    assert {e.id for e in m} == {"cli-x", "cli-y"}
    assert m.repair() == []


def _repairer(out: str, rounds: int, go) -> None:
    go.wait()
    import time

    for _ in range(rounds):
        if (Path(out) / "index.json").exists():
            done = AffordanceMemory(out, create=False).repair()
            # another writer's temp folder is alive: repair never deletes it, and never drops an entry
            assert not any(d.startswith(("dropped", "deleted empty")) for d in done), done
        time.sleep(0.01)


def test_build_add_and_two_repairs_at_once_keep_every_entry(tmp_path):
    """Two ``memory build --append`` of 3 episodes each, two writers adding 3 entries each and two
    processes repairing the memory in a loop, all at once: 12 entries, none lost, none half-written."""
    out = tmp_path / "m"
    AffordanceMemory(out)  # the folder exists, so the repairers find it from the start
    stores = [demo_store(tmp_path / f"demos{w}.zarr", seed=w) for w in range(2)]
    ctx = mp.get_context("fork")
    go = ctx.Event()
    procs = [ctx.Process(target=_builder, args=(str(s), str(out), go)) for s in stores]
    procs += [ctx.Process(target=_adder, args=(str(out), w, 3, go)) for w in range(2)]
    procs += [ctx.Process(target=_repairer, args=(str(out), 30, go)) for _ in range(2)]
    for p in procs:
        p.start()
    go.set()
    for p in procs:
        p.join(180)
    assert [p.exitcode for p in procs] == [0] * 6
    m = AffordanceMemory(out, create=False)
    assert len(m) == 12 and not m.skipped
    assert m.repair() == []
