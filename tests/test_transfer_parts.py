"""The part-level choice on rendered scenes of dev-set instances (never the test set): on a multi-drawer and
a multi-door object the naive choice (the handle holding the best dense-feature match) lands on the wrong
part and the part-level choice (part descriptions + the demonstrations' spatial prior + several sources)
picks the designated one; on a symmetric object (twin drawers, neither in front of the robot's prior) the
result says ``ambiguous`` and lists both candidates with their scores and contacts."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from afford_studio.affordance.bench import part_truths, wrong_part

pytestmark = [pytest.mark.render, pytest.mark.slow]


def _scene(task, cat, seed, noise_seed, part=None, level="easy"):
    from afford_studio.assets.catalog import get_asset
    from afford_studio.sim.tasks import render_task_scene

    ts = render_task_scene(task, cat, seed, level=level, noise_seed=noise_seed, part=part)
    return ts, part_truths(get_asset(cat, seed), ts.object_pose)


def _bench_memory_objects(task):
    """The benchmark's memory: the 5 training objects x 2 poses (``bench.bench_jobs``)."""
    from afford_studio.affordance.bench import bench_jobs

    return [(c, s, ns) for c, s, _, ns in bench_jobs(task, set_name="dev", instances=15)[1]]


def _memory(tmp_path, task, objects):
    from afford_studio.affordance.memory import AffordanceMemory

    mem = AffordanceMemory(tmp_path / f"mem-{task}")
    for cat, seed, ns in objects:
        ts, _ = _scene(task, cat, seed, ns)
        mem.add(task, ts.contact, ts.trajectory, ts.scene, category=cat, object_id=f"{cat}-{seed}",
                part=ts.entry.part, entry_id=f"{cat}-{seed}-{ns}")
    return mem


@pytest.fixture(scope="module")
def warm(render_ok):
    from afford_studio.sim.scene import SimScene

    keep = SimScene()  # keeps the renderer warm for the module's scenes
    keep.capture()
    yield keep


@pytest.fixture(scope="module")
def pipes():
    from afford_studio.affordance.pipeline import TransferPipeline

    parts = TransferPipeline()
    naive = TransferPipeline(encoder=parts.encoder, featurizer=parts.static.featurizer, part_choice="feature")
    return parts, naive


def _check_naive_wrong_parts_right(pipes, mem, task, ts, truths):
    parts, naive = pipes
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rp = parts.transfer(ts.scene, task, memory=mem)
        rn = naive.transfer(ts.scene, task, memory=mem)
    w_n, _, near_n = wrong_part(rn.c3d, truths, ts.entry.part)
    w_p, d_p, near_p = wrong_part(rp.c3d, truths, ts.entry.part)
    assert w_n and near_n != ts.entry.part, (near_n, rn.c3d)
    assert not w_p and near_p == ts.entry.part and d_p < 0.02, (near_p, d_p)
    assert np.linalg.norm(rp.c3d - ts.contact) < 0.03
    # the result lists every candidate, best first, the chosen one first with the highest score
    assert len(rp.candidates) >= 2
    assert [c.score for c in rp.candidates] == sorted((c.score for c in rp.candidates), reverse=True)
    np.testing.assert_allclose(rp.candidates[0].contact, rp.c3d)
    return rp


def test_multi_drawer_part_choice(warm, pipes, tmp_path_factory):
    # dev instance drawer_cabinet-10001 (rows of drawers); the naive match lands on the drawer above
    task = "PullDrawer"
    mem = _memory(tmp_path_factory.mktemp("md"), task, _bench_memory_objects(task))
    ts, truths = _scene(task, "drawer_cabinet", 10001, 1010010)
    _check_naive_wrong_parts_right(pipes, mem, task, ts, truths)


# dev instance refrigerator-10002: a main door under a freezer door; the naive match lands on the freezer's
MULTI_DOOR_TARGET = ("refrigerator", 10002, 1020020)


def test_multi_door_part_choice(warm, pipes, tmp_path_factory):
    task = "OpenDoor"
    mem = _memory(tmp_path_factory.mktemp("mdoor"), task, _bench_memory_objects(task))
    ts, truths = _scene(task, *MULTI_DOOR_TARGET)
    assert {t.name for t in truths if t.kind == "door"} >= {"door", "freezer_door"}
    _check_naive_wrong_parts_right(pipes, mem, task, ts, truths)


def test_ambiguous_on_twin_drawers(warm, pipes, tmp_path_factory):
    """drawer_cabinet-10008: two columns of identical drawers. With the source a one-column dresser and neither
    prior (weights 0: nothing says which twin the task means), the twins describe alike and match
    alike: ``ambiguous``, both twins among the candidates, each with its own contact on its own handle.
    (With the benchmark's memory the spatial prior decides: the task centres the designated twin in front of
    the robot; the multi-drawer test and the bench cover that.)"""
    from afford_studio.affordance.pipeline import TransferPipeline

    task = "PullDrawer"
    parts, _ = pipes
    mem = _memory(tmp_path_factory.mktemp("amb"), task, [("drawer_cabinet", 1, 100010)])  # one column
    ts, truths = _scene(task, "drawer_cabinet", 10008, 1010080)
    blind = TransferPipeline(encoder=parts.encoder, featurizer=parts.static.featurizer, part_weights={"world": 0.0},
                             ambiguity_margin=0.05, placement=0.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = blind.transfer(ts.scene, task, memory=mem)
    assert r.ambiguous, [(c.part_id, c.score) for c in r.candidates]
    near = [wrong_part(c.contact, truths, ts.entry.part)[2] for c in r.candidates[:2]]
    twin = {"drawer_0_0": "drawer_1_0", "drawer_1_0": "drawer_0_0"}[ts.entry.part]
    assert set(near) == {ts.entry.part, twin}
    assert r.candidates[0].score - r.candidates[1].score < 0.05
    assert r.summary()["ambiguous"] is True and len(r.summary()["candidates"]) == len(r.candidates)
    # picking a candidate = a contact override onto its handle: the dynamic part follows, no new choice
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r2 = blind.override(r, contact=r.candidates[1].contact)
    np.testing.assert_allclose(r2.c3d, r.candidates[1].contact)
    np.testing.assert_allclose(r2.tau[0], r2.c3d, atol=1e-9)


# dev instance oven-10009 (a range): a drop-down oven door (handle at its top edge, an inset window below it,
# the control panel above) over the storage drawer the task pulls. Before the edge walks stopped at the
# thin gap lines between parts, the door's walk ran on into the control panel and its lower boundary landed
# on the window's edge, so the door read as a drawer-like panel, the part choice took its handle, and the
# contact landed ~40 cm off (dev easy, this pose).
OVEN_TARGET = ("oven", 10009, 1020090)


def test_oven_door_above_drawer(warm, pipes, tmp_path_factory):
    from afford_studio.affordance.geometry import detect_handles
    from afford_studio.affordance.parts import describe_parts

    task = "PullDrawer"
    parts, _ = pipes
    ts, truths = _scene(task, *OVEN_TARGET)
    assert ts.entry.part == "drawer_0_2" and {t.kind for t in truths} == {"door", "drawer"}
    sc = ts.scene
    mask = parts.segmenter(sc)
    pts = sc.point_cloud(mask)
    handles = detect_handles(pts, sc.cam_to_world[:3, 3])
    descs = describe_parts(sc, mask, handles, pts)
    by_part = {}
    for d in descs:
        _, _, near = wrong_part(d.world, truths, ts.entry.part)
        by_part[near] = d
    assert set(by_part) == {"door_0_1", "drawer_0_2"}, sorted(by_part)
    door, drawer = by_part["door_0_1"], by_part["drawer_0_2"]
    # the oven door: handle at its top edge, hinged at the bottom, taller than the drawer front
    assert door.kind == "door" and door.hinge == "bottom", door.to_dict()
    assert drawer.kind == "drawer", drawer.to_dict()
    assert door.size[1] > 1.5 * drawer.size[1], (door.to_dict(), drawer.to_dict())
    # the oven door spans about 0.3-0.45 m (catalog: oven height x 0.55-0.62 minus the control panel)
    assert 0.25 < door.size[1] < 0.5, door.to_dict()
    mem = _memory(tmp_path_factory.mktemp("oven"), task, _bench_memory_objects(task))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = parts.transfer(sc, task, memory=mem)
    w, d, near = wrong_part(r.c3d, truths, ts.entry.part)
    assert not w and near == "drawer_0_2" and d < 0.02, (near, d)
    assert np.linalg.norm(r.c3d - ts.contact) < 0.03


# dev instances whose horizontal bars sit on panels of about the same proportions (1.6 times as tall as wide):
# a narrow tilt-out front hinged at the floor, its bar centred, and a sink door hinged at its side, its bar
# moved toward the free edge (``dynamic.hinge_across_bar``: the bar's place tells them apart)
TILT_FRONT = ("tilt_front_cabinet", 30003, 600003, "door_0_1")
SINK_DOOR = ("sink_cabinet", 30002, 600002, "door_0_1")


def test_hinge_reading_of_horizontal_bars_on_portrait_panels(warm, pipes, tmp_path_factory):
    from afford_studio.affordance.dynamic import fit_circle_3d

    task = "OpenDoor"
    parts, _ = pipes
    mem = _memory(tmp_path_factory.mktemp("flap"), task, [("flap_cabinet", 0, 1000000)])
    for (cat, seed, ns, part), want in ((TILT_FRONT, "drop"), (SINK_DOOR, "side")):
        ts, _ = _scene(task, cat, seed, ns, part=part)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            r = parts.transfer(ts.scene, task, memory=mem)
        art = r.info["articulation"]
        assert 1.55 < art["panel_ratio"] < 1.9, art
        ann = ts.part
        # the bar's front off its panel, as the camera sees it: the room behind the bar plus the bar's depth
        assert abs(art["bar_standoff"] - (ann.clearance + ann.handle.size[2])) < 0.006, (art, ann.clearance)
        assert np.linalg.norm(r.c3d - ts.contact) < 0.03
        truth_axis, axis = fit_circle_3d(ts.trajectory)[2], fit_circle_3d(r.tau)[2]
        assert abs(truth_axis[2]) > 0.9 if want == "side" else abs(truth_axis[2]) < 0.1  # the scene is what it says
        assert abs(axis @ truth_axis) > 0.95, (cat, art, axis, truth_axis)
        assert (art.get("hinge") == "across_bar") == (want == "side"), art
