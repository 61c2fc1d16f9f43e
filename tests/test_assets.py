"""Catalog: every category builds from a seed, loads in SAPIEN, its annotated joints move as annotated,
contact points lie on the handle mesh, instances are reproducible, splits are well formed."""

from __future__ import annotations

import json
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import sapien
import trimesh

from afford_studio.assets import cache, urdf as urdf_io
from afford_studio.assets.catalog import CATEGORIES, get_asset
from afford_studio.assets.splits import SPLITS, TASKS, task_splits, train_categories
from afford_studio.sim._physics import configure_object
from afford_studio.sim.scene import SimConfig, SimScene
from afford_studio.sim.tasks import TaskEnv, nominal_object_pose
from afford_studio.tasks import get_task

SEEDS = (0, 7)


def _handle_mesh(inst, part):
    """The handle's visual meshes of ``part`` in the object frame at the closed configuration."""
    urdf = Path(inst.urdf)
    root = ET.parse(urdf).getroot()
    T = urdf_io.link_world_transforms(root)
    link = next(l for l in root.findall("link") if l.get("name") == part.link)
    meshes = []
    for vis in link.findall("visual"):
        if "handle" in (vis.get("name") or "").lower():
            m = urdf_io.geom_mesh(vis.find("geometry"), urdf.parent)
            m.apply_transform(T[part.link] @ urdf_io.origin_matrix(vis.find("origin")))
            meshes.append(m)
    return trimesh.util.concatenate(meshes)


@pytest.mark.parametrize("category", list(CATEGORIES))
def test_category_builds_annotated_and_moves_in_sapien(category):
    sim = SimScene(SimConfig(render="off"))
    for k, seed in enumerate(SEEDS):
        inst = get_asset(category, seed)
        assert inst.parts and inst.default_part in inst.parts
        kinds = {p.kind for p in inst.parts.values()}
        assert set(CATEGORIES[category].kinds[:1]) <= kinds
        art = sim.load_urdf(inst.urdf, f"{category}_{seed}", fix_root=True)
        configure_object(art, inst)
        To = nominal_object_pose(inst, inst.part())
        To[1, 3] += 3.0 * (k + 1)  # keep instances apart
        art.set_root_pose(sapien.Pose(To))
        names = [j.get_name() for j in art.get_active_joints()]
        links = {l.get_name(): l for l in art.get_links()}
        for part in inst.parts.values():
            # annotation: joint, handle box, contact on the handle mesh, graspable bar
            assert part.joint in names, (category, seed, part.name)
            assert part.joint_type == ("revolute" if part.kind == "door" else "prismatic")
            assert abs(np.linalg.norm(part.axis) - 1) < 1e-6
            assert part.upper - part.lower >= part.open_target
            hm = _handle_mesh(inst, part)
            d = float(np.abs(trimesh.proximity.signed_distance(hm, np.asarray(part.contact)[None]))[0])
            assert d < 0.005, f"{category}-{seed} {part.name}: contact {d * 1000:.1f} mm off the handle mesh"
            assert part.handle.contains(np.asarray(part.contact), margin=0.002)
            assert 0.008 <= min(part.handle.size[1], part.handle.size[2]) and max(part.handle.size[1], part.handle.size[2]) <= 0.035
            assert part.clearance >= 0.012, f"{category}-{seed} {part.name}: {part.clearance:.3f} m behind the bar"
            assert part.trajectory().shape == (8, 3)
            # the simulator moves the contact point exactly along the annotated trajectory
            i = names.index(part.joint)
            q = np.zeros(len(names), dtype=np.float32)
            art.set_qpos(q)
            P0 = links[part.link].get_pose().to_transformation_matrix()
            c_world = To[:3, :3] @ part.contact + To[:3, 3]
            q[i] = part.open_target
            art.set_qpos(q)
            P1 = links[part.link].get_pose().to_transformation_matrix()
            moved = (P1 @ np.linalg.inv(P0) @ np.append(c_world, 1.0))[:3]
            expect = To[:3, :3] @ part.trajectory()[-1] + To[:3, 3]
            assert np.linalg.norm(moved - expect) < 2e-3, (category, seed, part.name, moved, expect)
            art.set_qpos(np.zeros(len(names), dtype=np.float32))
        # physics: a pull at the default part's contact point, along its opening direction, opens it
        part = inst.part()
        i = names.index(part.joint)
        art.set_qpos(np.zeros(len(names), dtype=np.float32))
        art.set_qvel(np.zeros(len(names), dtype=np.float32))
        for _ in range(150):
            qi = float(art.get_qpos()[i])
            M = To @ part.motion(qi)
            c = M[:3, :3] @ part.contact + M[:3, 3]
            t = part.trajectory(2, amount=min(part.open_target, qi + 0.02))
            d = (M @ np.linalg.inv(part.motion(qi)) @ np.append(t[1], 1))[:3] - c
            links[part.link].add_force_at_point(40.0 * d / max(np.linalg.norm(d), 1e-9), c)
            sim.step(1)
        assert float(art.get_qpos()[i]) > 0.2 * part.open_target, (category, seed, part.name, art.get_qpos()[i])


def test_handles_reachable_when_placed():
    cases = {(c, 0, get_asset(c, 0).default_part) for c in CATEGORIES}
    cases |= {(e.category, e.seed, e.part) for t in TASKS for e in task_splits(t)}
    for category, seed, part in sorted(cases):
        inst = get_asset(category, seed)
        if True:
            p = inst.part(part)
            T = nominal_object_pose(inst, p)
            g = T[:3, :3] @ p.grasp_center + T[:3, 3]
            assert 0.2 <= g[2] <= 0.8, (category, g)
            assert 0.55 <= g[0] <= 0.76
            # the object is in front of the robot and faces it (handle normal points to -x)
            n = T[:3, :3] @ np.asarray(p.handle.rotation)[:, 2]
            assert n[0] < -0.99


def test_reproducible_from_seed(tmp_path):
    a = cache._build("drawer_cabinet", 123, _mk(tmp_path / "a"))
    b = cache._build("drawer_cabinet", 123, _mk(tmp_path / "b"))
    da, db = a.to_json(), b.to_json()
    da.pop("urdf"), db.pop("urdf")
    assert json.dumps(da, sort_keys=True) == json.dumps(db, sort_keys=True)
    assert Path(a.urdf).read_text() == Path(b.urdf).read_text()
    c = cache._build("drawer_cabinet", 124, _mk(tmp_path / "c"))
    assert c.params != a.params


def _mk(p):
    p.mkdir(parents=True)
    return p


def test_cache_is_atomic_and_shared_between_processes(tmp_path):
    env = {"AFFORD_STUDIO_CACHE": str(tmp_path)}
    code = "from afford_studio.assets.catalog import get_asset; print(get_asset('microwave', 31337).urdf)"
    import os

    procs = [subprocess.Popen([sys.executable, "-c", code], env={**os.environ, **env}, stdout=subprocess.PIPE, text=True)
             for _ in range(2)]
    outs = [p.communicate(timeout=120)[0].strip() for p in procs]
    assert all(p.returncode == 0 for p in procs)
    assert outs[0] == outs[1] and Path(outs[0]).is_file()
    entries = list((tmp_path / "assets" / "microwave").iterdir())
    assert [e.name for e in entries] == [f"31337-v{cache.CATALOG_VERSION}"]  # no leftover temp folders
    assert (entries[0] / "instance.json").is_file()


def test_splits():
    for task in TASKS:
        entries = task_splits(task)
        by = {s: [e for e in entries if e.split == s] for s in SPLITS}
        assert all(len(v) >= 5 for v in by.values()), {s: len(v) for s, v in by.items()}
        train = set(train_categories(task))
        assert {e.category for e in by["unseen_instance"]} <= train
        assert not ({e.category for e in by["unseen_category"]} & train)
        assert not ({(e.category, e.seed) for e in by["seen_instance"]} & {(e.category, e.seed) for e in by["unseen_instance"]})
        kind = get_task(task).kind
        for e in entries:
            assert get_asset(e.category, e.seed).part(e.part).kind == kind
        assert task_splits(task, "train") == by["seen_instance"]
    assert len({c for t in TASKS for e in task_splits(t) for c in [e.category]}) >= 6



def test_extended_protocol_adds_drop_down_training_doors_and_is_never_an_eval_split():
    from afford_studio.assets.splits import BENCH_OBJECT_SEEDS, EXTRA_TRAIN, normalize_split

    extra = task_splits("OpenDoor", EXTRA_TRAIN)
    assert len(extra) == 5 and all(e.is_train and e.split == EXTRA_TRAIN for e in extra)
    assert {e.category for e in extra} == {"flap_cabinet"}
    unseen = {e.category for e in task_splits("OpenDoor", "unseen_category")}
    assert not ({e.category for e in extra} & unseen | {e.category for e in extra} & set(train_categories("OpenDoor")))
    assert all(e.seed < min(BENCH_OBJECT_SEEDS.values()) for e in extra)  # apart from the dev / test objects
    for e in extra:  # a drop-down door: horizontal hinge below the handle, opening toward the robot (-y, then down)
        part = get_asset(e.category, e.seed).part(e.part)
        assert part.kind == "door" and abs(part.axis[2]) < 1e-6 and abs(part.axis[1]) < 1e-6
        assert part.contact[2] - part.origin[2] > 0.15
        tau = part.trajectory()
        assert tau[-1][1] < tau[0][1] - 0.05 and tau[-1][2] < tau[0][2] - 0.02
    assert EXTRA_TRAIN not in {e.split for t in TASKS for e in task_splits(t)}  # never in "all" (the eval tables)
    assert task_splits("PullDrawer", EXTRA_TRAIN) == []
    with pytest.raises(ValueError, match="unknown split 'extra_train'"):
        normalize_split(EXTRA_TRAIN)  # where an eval split is taken


def test_scaled_protocol_gives_each_training_category_about_twenty_instances_apart_from_every_eval_object():
    from collections import Counter

    from afford_studio.assets.splits import BENCH_OBJECT_SEEDS, EXTRA_TRAIN, SCALED_TRAIN, normalize_split

    scaled = task_splits("OpenDoor", SCALED_TRAIN)
    assert all(e.is_train and e.split == SCALED_TRAIN for e in scaled)
    train = task_splits("OpenDoor", "seen_instance") + task_splits("OpenDoor", EXTRA_TRAIN) + scaled
    per_cat = Counter(e.category for e in train)
    assert set(per_cat) == set(train_categories("OpenDoor")) | {"flap_cabinet"}
    assert all(n == 20 for c, n in per_cat.items() if c != "wall_cabinet") and per_cat["wall_cabinet"] == 19
    ids = [e.object_id for e in train]
    assert len(set(ids)) == len(ids)  # no object twice
    evaluated = {e.object_id for e in task_splits("OpenDoor")} - {e.object_id for e in task_splits("OpenDoor", "train")}
    assert not set(ids) & evaluated and all(e.seed < min(BENCH_OBJECT_SEEDS.values()) for e in scaled)
    assert not {e.category for e in scaled} & {e.category for e in task_splits("OpenDoor", "unseen_category")}
    for e in scaled[::9]:  # every entry has a graspable door of its own
        assert get_asset(e.category, e.seed).part(e.part).kind == "door"
    assert SCALED_TRAIN not in {e.split for t in TASKS for e in task_splits(t)}  # never in "all" (the eval tables)
    assert task_splits("CloseDrawer", SCALED_TRAIN) == []
    assert normalize_split(SCALED_TRAIN, extra=True) == SCALED_TRAIN
    with pytest.raises(ValueError, match="unknown split 'scaled_train'"):
        normalize_split(SCALED_TRAIN)  # where an eval split is taken

def test_pulldrawer_scaled_protocol_has_twenty_instances_a_training_category_and_no_eval_object():
    from collections import Counter

    from afford_studio.assets.splits import BENCH_OBJECT_SEEDS, SCALED_TRAIN

    scaled = task_splits("PullDrawer", SCALED_TRAIN)
    train = task_splits("PullDrawer", "seen_instance") + scaled
    assert Counter(e.category for e in train) == {c: 20 for c in train_categories("PullDrawer")}
    ids = [e.object_id for e in train]
    assert len(set(ids)) == len(ids)
    evaluated = {e.object_id for e in task_splits("PullDrawer")} - {e.object_id for e in task_splits("PullDrawer", "train")}
    assert not set(ids) & evaluated and all(200 <= e.seed < min(BENCH_OBJECT_SEEDS.values()) for e in scaled)
    for e in scaled[::7]:
        assert get_asset(e.category, e.seed).part(e.part).kind == "drawer"


def test_objects_list_cli_json():
    out = subprocess.run([sys.executable, "-m", "afford_studio.cli", "objects", "list", "--task", "PullDrawer", "--json"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    rows = json.loads(out.stdout)
    assert {r["split"] for r in rows} == set(SPLITS)
    assert all({"category", "seed", "split", "part"} <= set(r) for r in rows)


def test_env_loads_every_split_entry_physics_only():
    # each entry builds a TaskEnv whose designated joint exists and starts where its task says: closed for the
    # opening tasks, open by the drawn amount for a closing one
    for task in TASKS:
        for e in task_splits(task)[::3]:
            env = TaskEnv(task, e, "easy", seed=0, sim_config=SimConfig(render="off"))
            env.reset()
            assert abs(env.part_opening() - env.initial_opening) < 1e-3
            assert (env.initial_opening == 0.0) == (env.spec.goal == "open")
            assert not env.success()


def test_target_part_error_names_the_kind_for_an_alias_task():
    from afford_studio.assets.splits import target_part

    # microwaves have doors only: the alias "pull_drawer" must reach the intended message, not a KeyError
    with pytest.raises(ValueError, match="microwave-0 has no drawer with a graspable handle"):
        target_part("pull_drawer", "microwave", 0)


def test_find_entry_and_default_task():
    from afford_studio.assets.splits import default_task, find_entry

    e = task_splits("PullDrawer", "unseen_instance")[1]
    assert find_entry("pull-drawer", e.category, e.seed) == e  # the split's own entry
    custom = find_entry("OpenDoor", "cabinet", 4242, split="")
    assert custom.split == "custom" and custom.part == get_asset("cabinet", 4242).default_part
    assert default_task("drawer_cabinet") == "PullDrawer" and default_task("refrigerator") == "OpenDoor"
    oven = get_asset("oven", 0)
    drawer = next(n for n, p in oven.parts.items() if p.kind == "drawer")
    assert default_task("oven") == "OpenDoor" and default_task("oven", 0, drawer) == "PullDrawer"
    with pytest.raises(ValueError, match="unknown category"):
        default_task("sofa")


def test_catalog_keeps_its_public_names():
    from afford_studio.assets import annotation, cache, catalog, generators

    assert catalog.get_asset is cache.get_asset and catalog.CATEGORIES is generators.CATEGORIES
    assert catalog.PartAnnotation is annotation.PartAnnotation and catalog.choose_default_part is annotation.choose_default_part
    for name in catalog.__all__:
        assert hasattr(catalog, name), name
