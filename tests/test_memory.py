"""Affordance memory on disk: add / list / remove / reopen, atomic writes under simulated crashes, corrupt
entries skipped with a warning naming them, fast lazy loading."""

from __future__ import annotations

import json
import os
import warnings

import numpy as np
import pytest

from afford_studio.affordance import memory as memmod
from afford_studio.affordance.memory import AffordanceMemory, MemoryEntryWarning
from afford_studio.perception.rgbd import RGBDScene


def small_scene(seed: int = 0, h: int = 48, w: int = 64) -> RGBDScene:
    rng = np.random.default_rng(seed)
    color = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    depth = np.full((h, w), 1.0, np.float32)
    mask = np.zeros((h, w), np.uint8)
    mask[10:30, 20:40] = 255
    K = np.array([[60.0, 0, w / 2], [0, 60.0, h / 2], [0, 0, 1]])
    return RGBDScene(color=color, depth=depth, K=K, cam_to_world=np.eye(4), mask=mask, meta={"i": seed})


class FakeEncoder:
    name = "fake"
    dim = 8
    crop_size = 32

    def embed(self, crops):
        return np.stack([np.resize(c.astype(np.float32).mean(axis=(0, 1)), 8) / 255.0 + 0.01 for c in crops])


def traj(c):
    return np.asarray(c) + np.linspace(0, 0.2, 8)[:, None] * np.array([0, -1.0, 0])


def add(mem, i, task="OpenDoor", **kw):
    c = np.array([0.5, 0.0, 0.4]) + 0.01 * (i % 40)  # inside the scene's bounds (validated on add)
    return mem.add(task, c, traj(c), small_scene(i), category=f"cat{i % 2}", object_id=f"obj{i}",
                   entry_id=f"e{i:03d}", **kw)


def test_add_list_remove_reopen(tmp_path):
    mem = AffordanceMemory(tmp_path / "m")
    for i in range(3):
        add(mem, i)
    add(mem, 3, task="PullDrawer")
    assert len(mem) == 4 and mem.tasks() == ["OpenDoor", "PullDrawer"]
    mem.remove("e001")
    m2 = AffordanceMemory(tmp_path / "m", create=False)
    assert sorted(e.id for e in m2) == ["e000", "e002", "e003"]
    e = m2["e002"]
    np.testing.assert_allclose(e.contact, [0.52, 0.02, 0.42])
    np.testing.assert_allclose(e.trajectory[0], e.contact)
    assert e.scene.color.shape == (48, 64, 3) and e.mask.sum() == 400
    assert e.points.shape[1] == 3 and len(e.points) > 0
    assert not (tmp_path / "m" / "entries" / "e001").exists()
    with pytest.raises(ValueError):
        add(m2, 2)  # duplicate id
    ents, Z = m2.features(FakeEncoder(), "OpenDoor")
    assert [x.id for x in ents] == ["e000", "e002"] and Z.shape == (2, 8)
    assert (tmp_path / "m" / "features-fake.npz").exists()


def test_crash_during_entry_write_leaves_memory_intact(tmp_path, monkeypatch):
    mem = AffordanceMemory(tmp_path / "m")
    add(mem, 0)
    add(mem, 1)
    real_save = memmod._atomic_save_npy

    def crash(path, arr):  # the process "dies" halfway through writing an entry
        real_save(path, arr)
        raise KeyboardInterrupt("simulated crash")

    monkeypatch.setattr(memmod, "_atomic_save_npy", crash)
    with pytest.raises(KeyboardInterrupt):
        add(mem, 2)
    monkeypatch.undo()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a clean reopen: no warnings at all
        m2 = AffordanceMemory(tmp_path / "m")
    assert sorted(e.id for e in m2) == ["e000", "e001"]
    assert not any(p.name.startswith(".tmp") for p in (tmp_path / "m" / "entries").iterdir())
    add(m2, 2)  # the same id can be written afterwards
    assert len(AffordanceMemory(tmp_path / "m")) == 3


def test_crash_between_entry_and_index_write(tmp_path, monkeypatch):
    mem = AffordanceMemory(tmp_path / "m")
    add(mem, 0)
    real_write = memmod.atomic_write_json

    def crash_on_index(path, obj, *a, **k):
        if path.name == "index.json":
            raise KeyboardInterrupt("simulated crash before the index is replaced")
        return real_write(path, obj, *a, **k)

    monkeypatch.setattr(memmod, "atomic_write_json", crash_on_index)
    with pytest.raises(KeyboardInterrupt):
        add(mem, 1)
    monkeypatch.undo()
    m2 = AffordanceMemory(tmp_path / "m")
    # the entry folder exists but was never committed to the index: invisible at load; it is complete on
    # disk, so repair() puts it back in the index instead of deleting it
    assert [e.id for e in m2] == ["e000"]
    assert (tmp_path / "m" / "entries" / "e001").exists()
    assert "recovered e001" in m2.repair()
    assert (tmp_path / "m" / "entries" / "e001").exists()
    assert sorted(e.id for e in AffordanceMemory(tmp_path / "m")) == ["e000", "e001"]
    json.loads((tmp_path / "m" / "index.json").read_text())  # index never half-written


def test_crash_during_index_write_keeps_old_index(tmp_path, monkeypatch):
    mem = AffordanceMemory(tmp_path / "m")
    add(mem, 0)
    real_write = memmod.atomic_write_json

    def torn_write(path, obj, *a, **k):  # writes half the bytes of a temp file, then dies
        if path.name != "index.json":
            return real_write(path, obj, *a, **k)
        data = json.dumps(obj).encode()
        (path.parent / f".{path.name}.x.tmp").write_bytes(data[: len(data) // 2])
        raise KeyboardInterrupt("simulated crash")

    monkeypatch.setattr(memmod, "atomic_write_json", torn_write)
    with pytest.raises(KeyboardInterrupt):
        add(mem, 1)
    monkeypatch.undo()
    m2 = AffordanceMemory(tmp_path / "m")
    assert [e.id for e in m2] == ["e000"]
    assert "deleted .index.json.x.tmp" in m2.repair()


def test_corrupt_entries_are_skipped_with_a_warning_naming_them(tmp_path):
    mem = AffordanceMemory(tmp_path / "m")
    for i in range(4):
        add(mem, i)
    root = tmp_path / "m" / "entries"
    (root / "e001" / "entry.json").write_text("{ not json")
    (root / "e002" / "scene" / "color.png").write_bytes(b"garbage")
    (root / "e003" / "points.npy").write_bytes(b"\x93NUMPY garbage")
    with pytest.warns(MemoryEntryWarning, match="e001"):
        m2 = AffordanceMemory(tmp_path / "m")
    assert sorted(e.id for e in m2) == ["e000", "e002", "e003"]
    # e002's scene is unreadable: retrieval features skip it with a warning naming it
    with pytest.warns(MemoryEntryWarning, match="e002"):
        ents, Z = m2.features(FakeEncoder(), "OpenDoor")
    assert sorted(e.id for e in ents) == ["e000", "e003"]
    with pytest.raises(memmod.EntryUnreadable, match="e003"):
        m2["e003"].points
    # the rest stays usable
    assert m2["e000"].scene.mask.any()
    # a corrupt index is rebuilt from the entry folders
    (tmp_path / "m" / "index.json").write_text("garbage")
    with pytest.warns(MemoryEntryWarning):
        m3 = AffordanceMemory(tmp_path / "m")
    assert "e000" in m3 and "e003" in m3


def test_loading_100_entries_reads_no_scene_and_embeds_nothing(tmp_path):
    """Opening a memory and its retrieval features comes from the index and the feature cache: no entry's
    scene is read and the encoder is not run (the speed of this is measured by the benchmarks)."""
    mem = AffordanceMemory(tmp_path / "m")
    enc = FakeEncoder()
    with mem.batch():
        for i in range(100):
            add(mem, i, encoder=enc)
    ents0, Z0 = mem.features(enc, "OpenDoor")  # writes the consolidated cache

    class CountingEncoder(FakeEncoder):
        calls = 0

        def embed(self, crops):
            CountingEncoder.calls += 1
            return super().embed(crops)

    m2 = AffordanceMemory(tmp_path / "m")
    ents, Z = m2.features(CountingEncoder(), "OpenDoor")
    assert len(m2) == 100 and Z.shape == (100, 8)
    np.testing.assert_array_equal(Z, Z0)
    assert CountingEncoder.calls == 0
    assert all(e._scene is None for e in ents)  # scenes stay on disk until asked for


def test_entries_dir_never_shows_partial_entries(tmp_path, monkeypatch):
    """While an entry is being written, a concurrent reader sees only committed entries."""
    mem = AffordanceMemory(tmp_path / "m")
    add(mem, 0)
    seen = []
    real_save = memmod._atomic_save_npy

    def spy(path, arr):
        real_save(path, arr)
        seen.append(sorted(e.id for e in AffordanceMemory(tmp_path / "m")))

    monkeypatch.setattr(memmod, "_atomic_save_npy", spy)
    add(mem, 1)
    assert seen and all(s == ["e000"] for s in seen)
    assert os.path.isdir(tmp_path / "m" / "entries" / "e001")


def test_memory_build_from_demo_dataset_and_cli(tmp_path, capsys):
    """``memory build`` reads the demonstration zarr (first-frame scene, contact, trajectory per episode)."""
    from afford_studio.affordance.commands import build_memory_from_demos, memory
    from afford_studio.data.replay import Episode, ReplayWriter

    path = tmp_path / "demos.zarr"
    w = ReplayWriter(path, n_points=16)
    for i in range(3):
        sc = small_scene(i)
        c = np.array([0.5, 0.0, 0.4]) + 0.01 * (i % 40)  # inside the scene's bounds (validated on add)
        T = 4
        w.append(Episode(
            point_cloud=np.zeros((T, 16, 3), np.float32), state=np.zeros((T, 16), np.float32),
            action=np.zeros((T, 9), np.float32), contact=c.astype(np.float32), trajectory=traj(c).astype(np.float32),
            scene={"color": sc.color, "depth": sc.depth, "mask": sc.mask, "K": sc.K, "cam_to_world": sc.cam_to_world,
                   "meta": {}},
            info={"task": "OpenDoor", "category": "cabinet", "seed": i % 2, "split": "seen_instance", "part": "door_0_0",
                  "level": "easy", "object_id": f"cabinet-{i % 2}", "noise_seed": i, "attempt": i}))
    n, problems = build_memory_from_demos([path], tmp_path / "mem", encoder=None, progress=False)
    assert n == 3 and not problems
    mem = AffordanceMemory(tmp_path / "mem", create=False)
    assert len(mem) == 3 and {e.object_id for e in mem} == {"cabinet-0", "cabinet-1"}
    e = sorted(mem, key=lambda e: e.id)[0]
    np.testing.assert_allclose(e.trajectory[0], e.contact, atol=1e-6)
    assert e.scene.mask.any() and e.origin.startswith("demo:")
    # per-object limit, and the CLI list
    n2, _ = build_memory_from_demos([path], tmp_path / "mem2", per_object=1, progress=False)
    assert n2 == 2
    memory("list", out=tmp_path / "mem")
    out = capsys.readouterr().out
    assert "3 entries" in out and "cabinet-1" in out
    memory("remove", out=tmp_path / "mem", entry=e.id)
    assert len(AffordanceMemory(tmp_path / "mem")) == 2


def test_memory_build_from_a_split_renders_its_objects_once(tmp_path, monkeypatch, capsys):
    """``memory build --split extra_train --task OpenDoor`` adds one render entry per added training object
    (the extended protocol's flap cabinets) and skips them on a rerun; bad input is one UsageError."""
    from types import SimpleNamespace

    import afford_studio.sim.tasks as tasks
    from afford_studio.affordance.commands import memory
    from afford_studio.errors import UsageError

    calls = []

    def fake_render(task, category, seed, level, noise_seed, part):  # the render itself is tested in test_workspace
        calls.append((task, category, seed, part))
        c = np.array([0.5, 0.0, 0.4]) + 0.01 * seed
        return SimpleNamespace(contact=c, trajectory=traj(c), scene=small_scene(seed))

    monkeypatch.setattr(tasks, "render_task_scene", fake_render)
    out = tmp_path / "mem"
    memory("build", out=out, split="extra_train", task="open_door")
    assert [c[1:3] for c in calls] == [("flap_cabinet", s) for s in range(5)]
    mem = AffordanceMemory(out, create=False)
    assert {e.object_id for e in mem} == {f"flap_cabinet-{s}" for s in range(5)}
    assert {e.split for e in mem} == {"extra_train"} and {e.task for e in mem} == {"OpenDoor"}
    memory("build", out=out, split="extra_train", task="OpenDoor")
    assert len(calls) == 5 and "5 entries" in capsys.readouterr().out.splitlines()[-1]
    with pytest.raises(UsageError, match="unknown split 'nope'"):
        memory("build", out=out, split="nope")
    with pytest.raises(UsageError, match="not both"):
        memory("build", out=out, split="extra_train", data=[tmp_path / "demos.zarr"])
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    with pytest.raises(UsageError, match="not an afford-studio memory"):
        memory("build", out=tmp_path / "other", split="extra_train")
    assert (tmp_path / "other" / "notes.txt").read_text() == "mine" and len(calls) == 5
