"""kill -9 (SIGKILL) of the writers, as real processes, at chosen points (inside an append before its commit,
after the scene is written, before a memory's index is written) and at random times: the replay writer
that ``collect`` stores through, ``memory build`` and ``memory add``. After the kill every reader opens
what is left without a traceback, what was committed is intact, repair deletes only the dead writer's
leftovers, and a resumed run ends byte-identical to an uninterrupted one."""

from __future__ import annotations

import multiprocessing as mp
import os
import random
import signal
from pathlib import Path

import numpy as np
import pytest
import zarr

from afford_studio.affordance.memory import AffordanceMemory
from tests.fuzz_util import snapshot
from tests.test_memory import FakeEncoder, small_scene, traj

pytestmark = pytest.mark.slow  # ~25 s: 18 forked writers killed and resumed

N_EPISODES = 4


def _episode(i: int):
    from afford_studio.data.replay import Episode

    rng = np.random.default_rng(i)
    sc = small_scene(i)
    c = np.array([0.0, 0.0, 0.95]) + 0.01 * i
    L = 30 + 7 * i
    return Episode(point_cloud=rng.random((L, 256, 3)).astype(np.float32), state=rng.random((L, 16)).astype(np.float32),
                   action=rng.random((L, 9)).astype(np.float32), contact=c.astype(np.float32),
                   trajectory=traj(c).astype(np.float32),
                   scene={"color": sc.color, "depth": sc.depth, "mask": sc.mask, "K": sc.K, "cam_to_world": sc.cam_to_world,
                          "meta": {}},
                   info={"task": "OpenDoor", "category": "cabinet", "seed": i, "split": "seen_instance", "part": "door_0",
                         "level": "easy", "object_id": f"cabinet-{i}", "noise_seed": i, "attempt": i})


def _write_all(path: Path, start: int = 0) -> None:
    from afford_studio.data.replay import ReplayWriter

    w = ReplayWriter(path, n_points=256)
    for i in range(w.n_episodes if start is None else start, N_EPISODES):
        w.append(_episode(i))


def _writer_child(path: str, hook_episode: int, stage: str, q) -> None:
    """Append every episode; at ``hook_episode`` pause at ``stage`` (and tell the parent) to be killed there."""
    from afford_studio.data.replay import ReplayWriter

    orig = ReplayWriter._write_scene

    def hooked(self, i, ep):
        if i == hook_episode and stage == "before-scene":
            q.put("paused")
            signal.pause()
        orig(self, i, ep)
        if i == hook_episode and stage == "before-commit":
            q.put("paused")
            signal.pause()

    ReplayWriter._write_scene = hooked
    w = ReplayWriter(path, n_points=256)
    for i in range(N_EPISODES):
        w.append(_episode(i))
        q.put(i)
    signal.pause()  # alive until killed, however fast the machine wrote


def _kill_when(target, args, until) -> None:
    """Run ``target(*args, q)`` in a forked process and SIGKILL it when ``until(q)`` returns."""
    ctx = mp.get_context("fork")
    q = ctx.Queue()
    p = ctx.Process(target=target, args=(*args, q))
    p.start()
    try:
        until(q)
    finally:
        os.kill(p.pid, signal.SIGKILL)
        p.join(60)
    assert p.exitcode == -signal.SIGKILL


def _arrays(path: Path) -> dict:
    """Every array (dtype, shape, bytes) and every attribute of the store, for an exact comparison."""
    root = zarr.open_group(str(path), mode="r")
    out = {"attrs": dict(root.attrs)}

    def walk(g, prefix):
        for name, a in g.arrays():
            v = np.asarray(a[...])
            out[prefix + name] = (str(v.dtype), v.shape, v.tobytes())
        for name, sub in g.groups():
            out[prefix + name + "/.attrs"] = dict(sub.attrs)
            walk(sub, prefix + name + "/")

    walk(root, "")
    return out


@pytest.fixture(scope="module")
def clean_store(tmp_path_factory):
    p = tmp_path_factory.mktemp("clean") / "d.zarr"
    _write_all(p)
    return _arrays(p)


KILLS = [(0, "before-scene"), (0, "before-commit"), (2, "before-scene"), (2, "before-commit"), (3, "before-commit")]


@pytest.mark.parametrize("episode, stage", KILLS)
def test_kill_9_inside_an_append_then_resume_is_byte_identical(tmp_path, clean_store, episode, stage):
    from afford_studio.data.dataset import WindowDataset
    from afford_studio.data.replay import episode_infos

    p = tmp_path / "d.zarr"

    def until(q):
        while q.get(timeout=120) != "paused":
            pass

    _kill_when(_writer_child, (str(p), episode, stage), until)
    infos = episode_infos(p)  # readable, and only the committed episodes
    assert [i["attempt"] for i in infos] == list(range(episode))
    if episode:
        assert WindowDataset(p, horizon=4, n_obs=2, n_action=2).n_episodes == episode
    _write_all(p, start=None)  # resume: the uncommitted rows are dropped and written again
    assert _arrays(p) == clean_store


@pytest.mark.parametrize("trial", range(4))
def test_kill_9_at_a_random_time_then_resume_is_byte_identical(tmp_path, clean_store, trial):
    from afford_studio.data.replay import episode_infos

    p = tmp_path / "d.zarr"
    rnd = random.Random(trial)

    def until(q):
        import time

        q.get(timeout=120)  # the first episode is committed
        t0 = time.monotonic()
        q.get(timeout=120)  # and the second: the time one append takes on this machine
        time.sleep(rnd.uniform(0.0, 1.5) * (time.monotonic() - t0))

    _kill_when(_writer_child, (str(p), -1, "none"), until)
    n = len(episode_infos(p))
    assert 1 <= n <= N_EPISODES
    _write_all(p, start=None)
    assert _arrays(p) == clean_store


# ---------------------------------------------------------------------- memory build / memory add
def _demo_store(path: Path) -> Path:
    from tests.test_fuzz_concurrency import demo_store

    return demo_store(path, n=4)


def _build_child(data: str, out: str, stop_after: int, q) -> None:
    import afford_studio.perception.features as feats

    feats.make_global_encoder = lambda spec=None: FakeEncoder()
    orig = AffordanceMemory.add
    count = [0]

    def add(self, *a, **k):
        r = orig(self, *a, **k)
        count[0] += 1
        if count[0] == stop_after:
            q.put("paused")
            signal.pause()
        return r

    AffordanceMemory.add = add
    from afford_studio.affordance.commands import build_memory_from_demos

    build_memory_from_demos([Path(data)], Path(out), append=False, progress=False)
    q.put("done")


def _build(data: Path, out: Path) -> None:
    import afford_studio.perception.features as feats
    from afford_studio.affordance.commands import build_memory_from_demos

    old = feats.make_global_encoder
    feats.make_global_encoder = lambda spec=None: FakeEncoder()
    try:
        build_memory_from_demos([data], out, append=False, progress=False)
    finally:
        feats.make_global_encoder = old


def _entries(out: Path) -> dict:
    m = AffordanceMemory(out, create=False)
    assert not m.skipped
    return {f"{e.task}/{e.object_id}/{e.origin.rsplit('#', 1)[-1]}": (e.contact.tolist(), e.trajectory.tolist())
            for e in m} | {"n": len(m)}


@pytest.mark.parametrize("stop_after", [1, 3])
@pytest.mark.parametrize("existing", [False, True])
def test_kill_9_of_memory_build_leaves_the_old_memory_and_a_rerun_completes(tmp_path, stop_after, existing):
    data = _demo_store(tmp_path / "d.zarr")
    out = tmp_path / "M"
    if existing:  # an earlier memory, of another store: it must survive the killed rebuild whole
        from tests.test_fuzz_concurrency import demo_store

        _build(demo_store(tmp_path / "old.zarr", n=2, seed=5), out)
    before = snapshot(out)

    def until(q):
        assert q.get(timeout=120) == "paused"

    _kill_when(_build_child, (str(data), str(out), stop_after), until)
    assert snapshot(out) == before  # the build writes under a temp name: the old memory (or none) is untouched
    if existing:
        assert _entries(out)["n"] == 2
    left = sorted(p.name for p in tmp_path.glob(".M.*"))
    assert len(left) == 2 and left[1] == left[0] + ".pid"  # the dead build's temp folder and its owner file
    (tmp_path / ".M.notmine.tmp").mkdir()  # temp-looking, but no owner file: never removed
    _build(data, out)
    assert sorted(p.name for p in tmp_path.glob(".M.*")) == [".M.notmine.tmp"]  # the dead build's pair removed
    clean = tmp_path / "clean"
    _build(data, clean)
    assert _entries(out) == _entries(clean) and _entries(out)["n"] == 4
    assert AffordanceMemory(out, create=False).repair() == []


def _add_child(out: str, n: int, pause_at: int, q) -> None:
    mem = AffordanceMemory(out)
    orig = AffordanceMemory._write_index

    def write_index(self, *a, **k):
        if len(self._added) and self._added[-1] == f"a{pause_at}":
            q.put("paused")
            signal.pause()
        return orig(self, *a, **k)

    AffordanceMemory._write_index = write_index
    for k in range(n):
        c = np.array([0.5, 0.0, 0.4]) + 0.01 * k
        mem.add("OpenDoor", c, traj(c), small_scene(k), entry_id=f"a{k}", encoder=FakeEncoder())
        q.put(k)
    signal.pause()  # alive until killed, however fast the machine wrote


@pytest.mark.parametrize("pause_at", [0, 2])
def test_kill_9_of_memory_add_before_its_index_write_is_recovered_by_repair(tmp_path, pause_at):
    out = tmp_path / "M"

    def until(q):
        while q.get(timeout=120) != "paused":
            pass

    _kill_when(_add_child, (str(out), 4, pause_at), until)
    m = AffordanceMemory(out, create=False)
    assert {e.id for e in m} <= {f"a{k}" for k in range(pause_at + 1)} and not m.skipped
    done = m.repair()
    assert f"recovered a{pause_at}" in done, done
    assert all(d.startswith(("recovered", "deleted .tmp-", "deleted .")) for d in done), done
    assert {e.id for e in AffordanceMemory(out, create=False)} == {f"a{k}" for k in range(pause_at + 1)}


@pytest.mark.parametrize("trial", range(3))
def test_kill_9_of_memory_add_at_a_random_time_loses_no_committed_entry(tmp_path, trial):
    out = tmp_path / "M"
    rnd = random.Random(100 + trial)
    added: list[int] = []

    def until(q):
        import time

        added.append(q.get(timeout=120))
        t0 = time.monotonic()
        added.append(q.get(timeout=120))  # one add's time on this machine scales the random wait
        time.sleep(rnd.uniform(0.0, 10.0) * (time.monotonic() - t0))
        while not q.empty():
            v = q.get()
            if isinstance(v, int):
                added.append(v)

    _kill_when(_add_child, (str(out), 40, -1), until)
    m = AffordanceMemory(out, create=False)
    m.repair()
    ids = {e.id for e in AffordanceMemory(out, create=False)}
    assert {f"a{k}" for k in added} <= ids <= {f"a{k}" for k in range(40)} and len(ids) < 40
    assert not AffordanceMemory(out, create=False).skipped


# ---------------------------------------------------------------------- collect, as a command line
@pytest.mark.render
def test_kill_9_of_collect_then_resume_is_byte_identical_to_a_clean_collection(tmp_path, render_ok):
    """``afford-studio collect`` killed (SIGKILL) once its first demo is committed, then run again: the
    store equals (every array, attribute and scene, byte for byte) one collected without interruption."""
    import subprocess
    import sys
    import time

    from afford_studio.data.replay import episode_infos

    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": str(root), "OMP_NUM_THREADS": "1"}

    def collect(out):
        return [sys.executable, "-m", "afford_studio.cli", "collect", "--task", "PullDrawer", "--episodes", "3",
                "--out", str(out), "--seed", "5", "--n-points", "64", "--width", "96", "--height", "72",
                "--obs-width", "96", "--obs-height", "72"]

    clean, out = tmp_path / "clean.zarr", tmp_path / "killed.zarr"
    subprocess.run(collect(clean), env=env, check=True, capture_output=True, timeout=900)
    p = subprocess.Popen(collect(out), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 600
        while time.monotonic() < deadline and p.poll() is None:
            try:
                if len(episode_infos(out)) >= 1:
                    break
            except Exception:  # not created yet
                pass
            time.sleep(0.2)
    finally:
        p.kill()  # SIGKILL
        p.wait(60)
    assert p.returncode == -signal.SIGKILL
    assert 1 <= len(episode_infos(out)) < 3
    subprocess.run(collect(out), env=env, check=True, capture_output=True, timeout=900)
    a, b = _arrays(out), _arrays(clean)
    for d in (a, b):  # each episode's wall time is the only thing that may differ
        for ep in d["attrs"]["episodes"] + d["attrs"].get("failures", []):
            ep.pop("seconds", None)
    assert a == b
