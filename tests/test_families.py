"""Object families: each family's construction shows in its annotated geometry, its instances are drawn
from their own seed ranges and never join a task split, each renders in front of the robot, and the
scripted expert opens two of them from rendered observations."""

from __future__ import annotations

import numpy as np
import pytest

from afford_studio.assets import generators
from afford_studio.assets.annotation import MIN_CLEARANCE
from afford_studio.assets.catalog import CATEGORIES, get_asset
from afford_studio.assets.families import (
    FAMILIES, FAMILY_OBJECT_SEEDS, FAMILY_SPLIT, family_categories, family_instances, family_names, family_of,
)
from afford_studio.assets.splits import TASK_KIND, TASKS, find_entry
from afford_studio.sim.tasks import nominal_object_pose
from afford_studio.tasks import get_task

FAMILY_TASKS = [(f, t) for f, fam in FAMILIES.items() for t in fam.tasks]


def _radius(part) -> float:
    """Distance of the grip centre from a side hinge's axis (object frame)."""
    a, o, g = np.asarray(part.axis), np.asarray(part.origin), np.asarray(part.grasp_center)
    d = g - o
    return float(np.linalg.norm(d - (d @ a) * a))


def test_registry_names_catalog_categories_apart_from_every_task_split():
    from afford_studio.assets import splits

    assert len(FAMILIES) >= 5
    assert family_categories() <= set(CATEGORIES)
    for name, fam in FAMILIES.items():
        categories, tasks = fam  # the (categories, tasks) pair
        assert categories and set(tasks) <= set(TASKS)
        assert fam.kinds == tuple(TASK_KIND[t] for t in tasks)
        for c in categories:
            assert family_of(c) == name
            assert {TASK_KIND[t] for t in tasks} <= set(CATEGORIES[c].kinds)
    assert family_of("drawer_cabinet") is None
    # no family category in any split table, training table or benchmark category list: the task splits'
    # numbers cannot change when families are added
    used = {c for t in TASKS for items in get_task(t).splits.values() for c, _ in items}
    used |= {c for t in TASKS for c, _ in get_task(t).extra_train}
    used |= {c for t in TASKS for c, _, _ in get_task(t).scaled_train}
    used |= {c for t in TASKS for c in splits.train_categories(t) + splits._unseen_categories(t)}
    assert not used & family_categories()
    assert family_names("PullDrawer") == ["mixed_cabinet", "vertical_handle_dresser"]
    assert set(family_names("OpenDoor")) == {"mixed_cabinet", "sink_cabinet", "tall_cabinet", "wide_door_cabinet",
                                             "low_flap_cabinet", "tilt_front_cabinet"}


def test_family_instances_come_from_their_seed_set_and_are_reproducible():
    dev = family_instances("PullDrawer", "vertical_handle_dresser", "dev", 3)
    assert [e.seed for e in dev] == [30000, 30001, 30002]  # every dresser has a graspable drawer
    assert all(e.split == FAMILY_SPLIT and e.category == "vertical_handle_dresser" and not e.is_train for e in dev)
    assert family_instances("pull_drawer", "vertical_handle_dresser", "dev", 3) == dev
    test = family_instances("OpenDoor", "mixed_cabinet", "test", 2)
    assert all(FAMILY_OBJECT_SEEDS["test"][0] <= e.seed < FAMILY_OBJECT_SEEDS["test"][1] for e in test)
    for e in dev + test:
        assert get_asset(e.category, e.seed).part(e.part).kind == TASK_KIND[e.task]
        assert find_entry(e.task, e.category, e.seed, split=FAMILY_SPLIT) == e
    lo, hi = zip(*FAMILY_OBJECT_SEEDS.values())
    assert all(h <= l2 for h, l2 in zip(sorted(hi)[:-1], sorted(lo)[1:]))  # the seed ranges never overlap
    assert min(lo) > 20_999  # and lie above the benchmark splits' dev / test ranges
    assert family_instances("OpenDoor", "sink_cabinet", "train", 0) == []


def test_family_instances_refuse_what_does_not_exist():
    with pytest.raises(ValueError, match=r"unknown family 'oven'; choose one of \['mixed_cabinet'"):
        family_instances("OpenDoor", "oven", "dev", 1)
    with pytest.raises(ValueError, match=r"family 'tall_cabinet' has no drawers for PullDrawer; it serves \['OpenDoor'\]"):
        family_instances("PullDrawer", "tall_cabinet", "dev", 1)
    with pytest.raises(ValueError, match=r"unknown seed set 'val'; choose one of \['dev', 'test', 'train'\]"):
        family_instances("OpenDoor", "tall_cabinet", "val", 1)
    with pytest.raises(ValueError, match="unknown task 'Push'"):
        family_instances("Push", "tall_cabinet", "dev", 1)


def test_fronts_are_thin_or_thick():
    rng = np.random.default_rng(0)
    draws = [generators._front_thickness(rng) for _ in range(200)]
    thin = [t for t, k in draws if k == "thin"]
    thick = [t for t, k in draws if k == "thick"]
    assert 60 < len(thin) < 140 and len(thin) + len(thick) == 200
    assert 0.008 <= min(thin) and max(thin) <= 0.012 and 0.03 <= min(thick) and max(thick) <= 0.045


@pytest.mark.parametrize("family,task", FAMILY_TASKS)
def test_family_targets_are_graspable_and_within_reach(family, task):
    for e in family_instances(task, family, "dev", 3):
        inst = get_asset(e.category, e.seed)
        p = inst.part(e.part)
        assert p.kind == TASK_KIND[task] and p.clearance >= MIN_CLEARANCE
        T = nominal_object_pose(inst, p)
        g = T[:3, :3] @ p.grasp_center + T[:3, 3]
        assert 0.2 <= g[2] <= 0.8, (e.object_id, g)
        if p.kind == "drawer":
            assert p.upper >= 0.24, (e.object_id, p.upper)  # >= 0.24 m of travel
        assert inst.params["front"] in ("thin", "thick")


def test_mixed_cabinet_fronts_mix_doors_and_drawers():
    layouts = set()
    for seed in range(30000, 30004):
        inst = get_asset("mixed_cabinet", seed)
        kinds = [p.kind for p in inst.parts.values()]
        assert "door" in kinds and "drawer" in kinds
        types = inst.params["compartment_types"]
        mask = np.asarray(inst.params["compartment_mask"])
        assert sorted(np.unique(mask)) == list(range(len(types)))  # every leaf of the partition is a compartment
        rows, cols = inst.params["grid"]
        assert mask.shape == (rows, cols)
        layouts.add(tuple(map(tuple, mask.tolist())))
        for p in inst.parts.values():
            if p.kind == "door":
                assert abs(abs(p.axis[2]) - 1) < 1e-6  # side-hinged
    assert len(layouts) >= 3  # the partitions differ from seed to seed


def test_sink_cabinet_doors_swing_under_a_countertop_with_a_basin():
    import xml.etree.ElementTree as ET

    from afford_studio.assets import urdf as urdf_io

    for seed in range(30000, 30003):
        inst = get_asset("sink_cabinet", seed)
        root = ET.parse(inst.urdf).getroot()
        T = urdf_io.link_world_transforms(root)
        links = {l.get("name"): l for l in root.findall("link")}

        def z_range(link, prefix=""):
            zs = []
            for v in links[link].findall("visual"):
                if (v.get("name") or "").removeprefix("obj_").startswith(prefix):
                    m = urdf_io.geom_mesh(v.find("geometry"), root_dir)
                    m.apply_transform(T[link] @ urdf_io.origin_matrix(v.find("origin")))
                    zs += [m.bounds[0, 2], m.bounds[1, 2]]
            return min(zs), max(zs)

        from pathlib import Path

        root_dir = Path(inst.urdf).parent
        corpus = next(n for n in links if n.endswith("corpus"))
        names = [v.get("name").removeprefix("obj_") for v in links[corpus].findall("visual")]
        assert any(n.startswith("countertop") for n in names) and "basin_bottom" in names and "faucet_post" in names
        counter_lo = z_range(corpus, "countertop")[0]
        basin_lo = z_range(corpus, "basin")[0]
        doors = [p for p in inst.parts.values() if p.kind == "door"]
        assert all(z_range(p.link)[1] < counter_lo for p in doors)  # the doors swing clear of the slab
        assert len(doors) == (2 if len(inst.params["compartment_types"]) - inst.params["false_front"] == 2 else 1)
        for p in doors:
            assert abs(abs(p.axis[2]) - 1) < 1e-6
            assert p.handle.center[2] + p.handle.size[0] / 2 < counter_lo  # the handles sit below the top
        if len(doors) == 2:
            assert np.allclose(np.asarray(doors[0].axis), -np.asarray(doors[1].axis))  # hinged on opposite sides
        assert basin_lo < counter_lo - 0.05  # the basin hangs into the cabinet


def test_tall_cabinet_doors_are_tall_narrow_with_bars_at_reach_height():
    for seed in range(30000, 30004):
        inst = get_asset("tall_cabinet", seed)
        p = inst.part()
        H, W = inst.params["height"], inst.params["width"]
        n_cols = len(inst.params["compartment_mask"][0])
        assert H >= 0.9 and H / (W / n_cols) >= 2.4
        assert p.handle_orientation == "vertical" and p.handle.size[0] >= 0.1
        assert 0.4 <= p.grasp_center[2] <= 0.64


def test_vertical_handle_dresser_moves_its_handles():
    seen = set()
    for seed in range(30000, 30008):
        inst = get_asset("vertical_handle_dresser", seed)
        style = inst.params["style"]
        seen.add(style)
        for p in inst.parts.values():
            assert p.kind == "drawer"
            assert p.handle_orientation == ("horizontal" if style == "offset" else "vertical"), (seed, p.name)
            assert p.clearance >= MIN_CLEARANCE
        if style != "vertical":  # off the front's centre by a good part of the free room
            shift = inst.params["handle_shifts"][inst.default_part]
            assert abs(shift[0]) >= 0.5
    assert seen == {"vertical", "vertical_edge", "offset"}


def test_wide_door_cabinet_handles_are_far_from_the_hinge():
    radii = []
    for seed in range(30000, 30006):
        inst = get_asset("wide_door_cabinet", seed)
        p = inst.part()
        assert abs(abs(p.axis[2]) - 1) < 1e-6
        r = _radius(p)
        assert abs(r - inst.params["radius"]) < 0.015, (seed, r, inst.params["radius"])
        radii.append(r)
    assert 0.42 - 0.015 <= min(radii) and max(radii) <= 0.6 + 0.015 and max(radii) > 0.5


def test_low_flap_cabinet_flaps_drop_down_near_the_floor():
    for seed in range(30000, 30004):
        inst = get_asset("low_flap_cabinet", seed)
        p = inst.part()
        assert p.kind == "door" and abs(p.axis[2]) < 1e-6  # hinged about a horizontal axis
        assert p.origin[2] <= 0.07 and 0.3 <= p.grasp_center[2] <= 0.52  # hinge at the floor, handle on top
        tau = p.trajectory()
        assert tau[-1][1] < tau[0][1] - 0.1 and tau[-1][2] < tau[0][2] - 0.03  # opens toward the front, down


def test_tilt_front_cabinet_fronts_drop_down_from_the_floor_with_far_handles():
    radii = []
    for seed in range(30000, 30006):
        inst = get_asset("tilt_front_cabinet", seed)
        p = inst.part()
        assert p.kind == "door" and abs(p.axis[2]) < 1e-6  # hinged about a horizontal axis
        T = nominal_object_pose(inst, p)
        hinge_z = (T[:3, :3] @ np.asarray(p.origin) + T[:3, 3])[2]
        assert hinge_z < 0.08, (seed, hinge_z)  # a floor hinge (under the routing's 0.1 m)
        radii.append(_radius(p))
        tau = p.trajectory()
        assert tau[-1][1] < tau[0][1] - 0.1 and tau[-1][2] < tau[0][2] - 0.05  # opens toward the front, down
    # hinge to handle 0.44-0.6 m: past the low flaps' 0.3-0.42 m, as far as a dishwasher's
    assert 0.43 <= min(radii) and max(radii) <= 0.61 and max(radii) > 0.5, radii


def _cli(*args):
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "afford_studio.cli", *args], capture_output=True, text=True, timeout=120)


def test_cli_lists_families_and_refuses_unknown_names():
    import json

    r = _cli("objects", "families", "--task", "pull_drawer", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout) == [
        {"family": "mixed_cabinet", "categories": ["mixed_cabinet"], "tasks": ["OpenDoor", "PullDrawer"]},
        {"family": "vertical_handle_dresser", "categories": ["vertical_handle_dresser"], "tasks": ["PullDrawer"]},
    ]
    r = _cli("objects", "categories")
    assert r.returncode == 0 and all(f in r.stdout for f in FAMILIES)
    r = _cli("objects", "screenshots", "--category", "sink_cabinet", "nope", "--out", "unused-folder")
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.strip().splitlines() == [
        "afford-studio objects: --category: unknown category 'nope'; choose from " + ", ".join(CATEGORIES)]
    r = _cli("objects", "families", "--task", "push")
    assert r.returncode == 2
    assert r.stderr.strip() == "afford-studio objects: --task: unknown task 'push'; choose one of ('OpenDoor', 'PullDrawer', 'CloseDrawer')"


@pytest.mark.slow  # one SAPIEN scene and render per family (~5-25 s each on 2 shared cores)
@pytest.mark.parametrize("family", list(FAMILIES))
def test_each_family_renders_in_front_of_the_robot(family, render_ok):
    from afford_studio.sim.tasks import render_task_scene

    task = FAMILIES[family].tasks[0]
    e = family_instances(task, family, "dev", 1)[0]
    ts = render_task_scene(task, e.category, e.seed, part=e.part)
    sc = ts.scene
    assert sc.color.shape[2] == 3 and sc.mask is not None
    assert (sc.mask > 0).mean() > 0.02, "the object hardly shows"
    u, v = np.round(sc.world_to_pixel(ts.contact)).astype(int)
    h, w = sc.mask.shape
    assert 0 <= u < w and 0 <= v < h
    m = sc.mask[max(v - 6, 0): v + 7, max(u - 6, 0): u + 7]
    assert (m > 0).any(), "the contact point does not land on the object's pixels"


@pytest.mark.slow
@pytest.mark.parametrize("family,task", [("sink_cabinet", "OpenDoor"), ("vertical_handle_dresser", "PullDrawer")])
def test_expert_opens_family_objects_and_the_camera_sees_them_open(family, task, render_ok):
    from afford_studio.demos.expert import run_expert
    from afford_studio.sim.scene import SimConfig
    from afford_studio.sim.tasks import TaskEnv

    e = family_instances(task, family, "dev", 1)[0]
    env = TaskEnv(task, e, "easy", seed=0, sim_config=SimConfig(render="on"))

    def object_points():
        sc = env.capture(with_meta=False)
        return sc.point_cloud(mask=sc.mask > 0)

    env.reset(seed=3)
    closed = object_points()
    res = run_expert(env, reset_seed=3)
    assert res.plan is not None, res.error
    assert res.success, (e.object_id, res.opening, res.grasped)
    assert res.opening >= get_task(task).threshold
    # the rendered object pixels show the part where it moved: points near the handle's open position, none
    # there before it opened
    c, _, _ = env.handle_box_world()
    near = lambda pts: int((np.linalg.norm(pts - c, axis=1) < 0.05).sum())  # noqa: E731
    assert near(object_points()) >= 20 and near(closed) == 0
    env.close()


def test_families_protocol_trains_on_family_instances_of_the_training_seeds_only():
    from afford_studio.assets.splits import FAMILY_TRAIN, normalize_split, task_splits

    entries = task_splits("OpenDoor", FAMILY_TRAIN)
    counts = dict(get_task("OpenDoor").family_train)
    assert {e.category for e in entries} == {FAMILIES[f].categories[0] for f in counts}
    lo, hi = FAMILY_OBJECT_SEEDS["train"]
    for fam, n in counts.items():
        mine = [e for e in entries if family_of(e.category) == fam]
        assert len(mine) == n and "OpenDoor" in FAMILIES[fam].tasks
        # the same objects family_instances draws from the training seeds, marked as training objects
        assert [(e.category, e.seed, e.part) for e in mine] == [
            (f.category, f.seed, f.part) for f in family_instances("OpenDoor", fam, "train", n)]
    assert all(e.split == FAMILY_TRAIN and e.is_train and lo <= e.seed < hi for e in entries)
    evaluated = {e.object_id for f in counts for s in ("dev", "test") for e in family_instances("OpenDoor", f, s, 15)}
    assert not evaluated & {e.object_id for e in entries}
    assert FAMILY_TRAIN not in {e.split for t in TASKS for e in task_splits(t)}  # never in "all" (the eval tables)
    assert task_splits("PullDrawer", FAMILY_TRAIN) == []
    with pytest.raises(ValueError, match="unknown split 'family_train'"):
        normalize_split(FAMILY_TRAIN)  # where an eval split is taken


def test_handle_protocol_trains_on_side_hinged_doors_with_horizontal_bars():
    """``handle_train``: OpenDoor's bar-door cabinets, training objects only (never a family, never in an eval
    split), each target door turning about a vertical hinge and held by a horizontal bar off its middle."""
    from afford_studio.assets.splits import HANDLE_TRAIN, normalize_split, task_splits

    every = task_splits("OpenDoor", HANDLE_TRAIN)
    assert {e.category for e in every} == {"bar_door_cabinet", "tight_bar_front_cabinet"}
    entries = [e for e in every if e.category == "bar_door_cabinet"]
    assert len(entries) == 20
    assert all(e.split == HANDLE_TRAIN and e.is_train for e in entries)
    assert family_of("bar_door_cabinet") is None and "bar_door_cabinet" not in family_categories()
    assert HANDLE_TRAIN not in {e.split for t in TASKS for e in task_splits(t)}
    assert task_splits("PullDrawer", HANDLE_TRAIN) == []
    with pytest.raises(ValueError, match="unknown split 'handle_train'"):
        normalize_split(HANDLE_TRAIN)
    for e in entries[:4]:
        p = get_asset(e.category, e.seed).part(e.part)
        assert p.joint_type == "revolute" and abs(abs(p.axis[2]) - 1.0) < 1e-6  # a side hinge
        assert p.handle_orientation == "horizontal"
        # the bar sits toward the free edge: farther from the hinge line than the door's middle
        params = get_asset(e.category, e.seed).params
        door_width = params["width"] / (2 if params["layout"] == 1 else 1)
        assert abs(p.contact[0] - p.origin[0]) > 0.5 * door_width


def test_handle_protocol_holds_drop_down_fronts_with_tight_bars():
    """``handle_train``'s tight-bar fronts: 30 training objects only, each a door hinged along a horizontal
    axis under 10 cm above the floor, its bar along the hinge with 3-4 cm behind it, where the floor-hinged
    families leave 4.5 cm or more."""
    from afford_studio.assets.splits import HANDLE_TRAIN, task_splits

    entries = [e for e in task_splits("OpenDoor", HANDLE_TRAIN) if e.category == "tight_bar_front_cabinet"]
    assert len(entries) == 30 and all(e.split == HANDLE_TRAIN and e.is_train for e in entries)
    assert family_of("tight_bar_front_cabinet") is None and "tight_bar_front_cabinet" not in family_categories()
    for e in entries[:4]:
        p = get_asset(e.category, e.seed).part(e.part)
        assert p.joint_type == "revolute" and abs(p.axis[2]) < 1e-6 and p.origin[2] < 0.1  # hinged at the floor
        assert p.handle_orientation == "horizontal" and 0.028 < p.clearance < 0.042
    for fam in ("low_flap_cabinet", "tilt_front_cabinet"):
        p = get_asset(fam, 30000).part(get_asset(fam, 30000).default_part)
        assert p.clearance > 0.045


def test_eval_takes_the_instances_after_a_family_cell_and_refuses_a_bad_offset(capsys):
    """``eval --family F --family-offset K``: the set's instances K.. of the family (15 after the cell's own
    with K = 15), episode i with noise seed ``seed + i``; the offset needs --family and stays in range."""
    from afford_studio.cli import main
    from afford_studio.eval.commands import MAX_FAMILY_OFFSET
    from afford_studio.eval.runner import make_specs

    cell = make_specs("OpenDoor", "seen_instance", "easy", 15, seed=700000, seed_set="test", family="sink_cabinet")
    after = make_specs("OpenDoor", "seen_instance", "easy", 30, seed=700015, seed_set="test", family="sink_cabinet",
                       family_offset=15)
    both = family_instances("OpenDoor", "sink_cabinet", "test", 30)
    assert [s.instance for s in cell] == [e.seed for e in both[:15]]
    assert [s.instance for s in after] == [e.seed for e in both[15:]] * 2  # cycled: each instance twice
    assert [s.seed for s in after] == list(range(700015, 700045)) and {s.split for s in after} == {FAMILY_SPLIT}
    for bad in (dict(family="sink_cabinet", family_offset=-1), dict(family_offset=15)):
        with pytest.raises(ValueError, match="needs a family and must be >= 0"):
            make_specs("OpenDoor", "seen_instance", "easy", 1, seed_set="test", **bad)
    for argv, message in ((["--family-offset", "15"], "--family-offset: skips instances of a family: it needs --family"),
                          (["--family", "sink_cabinet", "--family-offset", str(MAX_FAMILY_OFFSET + 1)],
                           f"--family-offset: must be in [0, {MAX_FAMILY_OFFSET}], got {MAX_FAMILY_OFFSET + 1}")):
        with pytest.raises(SystemExit) as ex:
            main(["eval", "--task", "OpenDoor", "--controller", "oracle", "--affordance", "gt", "--episodes", "1",
                  *argv])
        err = capsys.readouterr().err
        assert ex.value.code == 2 and message in err and len(err.strip().splitlines()) == 1, err


def test_family_bench_slots_stay_put_when_a_family_is_added_and_rows_can_be_chosen():
    from afford_studio.affordance.family_bench import EARLY_FAMILIES, family_plan

    for task in ("OpenDoor", "PullDrawer"):
        plan = family_plan(task, "test", 0)
        assert [f["slot"] for f in plan] == list(range(len(plan)))
        kinds = [f["kind"] for f in plan]
        early = [f for f in plan if f["family"] in EARLY_FAMILIES]
        late = [f for f in plan if f["kind"] == "held_out" and f["family"] not in EARLY_FAMILIES]
        left = [f for f in plan if f["kind"] == "left_out_training"]
        # the families of the benchmark's first runs, then the left-out training categories, then later families
        assert plan == early + left + late and kinds.count("left_out_training") == len(left) >= 2
        assert all(f["memory_categories"] and f["family"] not in f["memory_categories"] for f in plan)
    od = {f["family"]: f["slot"] for f in family_plan("OpenDoor", "test", 0)}
    assert od["low_flap_cabinet"] == 4 and od["cabinet"] == 5 and od["tilt_front_cabinet"] == 8
    some = family_plan("OpenDoor", "test", 0, only=["tilt_front_cabinet", "microwave"])
    assert [(f["family"], f["slot"]) for f in some] == [("microwave", od["microwave"]), ("tilt_front_cabinet", 8)]
    with pytest.raises(ValueError, match="OpenDoor has no family or left-out training category 'vertical_handle_dresser'"):
        family_plan("OpenDoor", "test", 0, only=["vertical_handle_dresser"])


def test_transfer_bench_family_option_refuses_what_it_cannot_run(tmp_path):
    out = tmp_path / "bench.json"
    r = _cli("transfer-bench", "--task", "OpenDoor", "--set", "test", "--family", "tilt_front_cabinet", "--json", str(out))
    assert r.returncode == 2 and r.stderr.strip() == (
        "afford-studio transfer-bench: --family selects rows of the family benchmark: add --families")
    r = _cli("transfer-bench", "--task", "all", "--set", "test", "--families", "--family", "low_flap_cabinet",
             "--json", str(out))
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        "afford-studio transfer-bench: --family: PullDrawer has no family or left-out training category "
        "'low_flap_cabinet'; choose from ['mixed_cabinet', 'vertical_handle_dresser', 'base_cabinet', 'drawer_cabinet']"]
    assert not out.exists()
