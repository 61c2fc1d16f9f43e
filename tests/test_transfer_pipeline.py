"""End to end on rendered task scenes: retrieval picks the same instance under pose noise, the pipeline
transfers contact and trajectory within a few cm, manual override recomputes the dynamic part, the geometric
object segmenter finds the object without a mask."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from afford_studio.perception.rgbd import RGBDScene

pytestmark = pytest.mark.render

TASK = "OpenDoor"
MEMORY_OBJECTS = [("cabinet", 1), ("microwave", 0), ("wall_cabinet", 0)]


@pytest.fixture(scope="module")
def scenes():
    from afford_studio.sim.scene import SimScene, render_available

    ok, why = render_available()
    if not ok:
        pytest.skip(why)
    from afford_studio.sim.tasks import render_task_scene

    keep = SimScene()  # keeps the renderer warm across the scenes below (first frame of each scene is fast)
    keep.capture()
    out = {}
    for cat, seed in MEMORY_OBJECTS:
        out[(cat, seed, 0)] = render_task_scene(TASK, cat, seed, level="easy", noise_seed=0)
    out[("cabinet", 1, 7)] = render_task_scene(TASK, "cabinet", 1, level="median", noise_seed=7)
    del keep
    return out


@pytest.fixture(scope="module")
def pipeline(scenes, tmp_path_factory):
    from afford_studio.affordance.memory import AffordanceMemory
    from afford_studio.affordance.pipeline import TransferPipeline

    mem = AffordanceMemory(tmp_path_factory.mktemp("mem") / "memory")
    for cat, seed in MEMORY_OBJECTS:
        ts = scenes[(cat, seed, 0)]
        mem.add(TASK, ts.contact, ts.trajectory, ts.scene, category=cat, object_id=f"{cat}-{seed}",
                entry_id=f"{cat}-{seed}")
    pipe = TransferPipeline(mem)
    pipe.warm_up()
    return pipe


@pytest.fixture(scope="module")
def result(scenes, pipeline):
    return pipeline.transfer(scenes[("cabinet", 1, 7)].scene, TASK)


def test_retrieval_picks_same_instance_under_pose_noise(scenes, pipeline):
    from afford_studio.affordance.retrieval import embed_scene, retrieve

    ts = scenes[("cabinet", 1, 7)]  # median noise: +-5 cm, +-5 deg
    z = embed_scene(pipeline.encoder, ts.scene.color, ts.scene.mask > 0)
    top = retrieve(pipeline.memory, TASK, z, pipeline.encoder, k=3)
    assert top[0].entry.object_id == "cabinet-1", [(r.id, r.score) for r in top]
    assert top[0].score > top[1].score
    # other tasks are never returned
    from afford_studio.affordance.retrieval import NoMemoryForTask

    with pytest.raises(NoMemoryForTask):
        retrieve(pipeline.memory, "PullDrawer", z, pipeline.encoder)


def test_pipeline_transfers_contact_and_trajectory(scenes, result):
    ts = scenes[("cabinet", 1, 7)]
    res = result
    assert res.source.object_id == "cabinet-1"
    assert np.linalg.norm(res.c3d - ts.contact) < 0.02
    np.testing.assert_allclose(res.tau[0], res.c3d, atol=1e-9)
    assert np.mean(np.linalg.norm(res.tau - ts.trajectory, axis=1)) < 0.03
    assert res.part_mask.any() and len(res.part_points) > 50 and 0 <= res.fitness <= 1
    assert set(res.timings) >= {"segment", "embed", "retrieve", "static", "parts", "icp", "trajectory", "total"}
    assert [r.score for r in res.retrieved] == sorted([r.score for r in res.retrieved], reverse=True)


def test_manual_override_recomputes_dynamic_part(scenes, pipeline, result):
    ts = scenes[("cabinet", 1, 7)]
    res = result
    o = pipeline.override(res, contact=ts.contact)
    np.testing.assert_allclose(o.tau[0], ts.contact, atol=1e-9)
    assert o.overridden and o.static is None
    assert set(o.timings) >= {"parts", "icp", "trajectory"} and "embed" not in o.timings
    # (its 0.3 s latency target is measured by bench/bench_transfer.py, not asserted here)
    # a pixel works too, and a different source re-matches against the cached target features
    u, v = np.round(ts.scene.world_to_pixel(ts.contact)).astype(int)
    o2 = pipeline.override(res, pixel=(u, v))
    assert np.linalg.norm(o2.c3d - ts.contact) < 0.01
    o3 = pipeline.override(res, source="wall_cabinet-0")
    assert o3.source.id == "wall_cabinet-0" and o3.static is not None


def test_geometric_segmentation_without_mask(scenes, pipeline):
    from afford_studio.perception.segmentation import GeometricSegmenter, mask_iou

    ts = scenes[("cabinet", 1, 7)]
    sc = ts.scene
    bare = RGBDScene(color=sc.color, depth=sc.depth, K=sc.K, cam_to_world=sc.cam_to_world)
    m = GeometricSegmenter()(bare)
    assert mask_iou(m, sc.mask > 0) > 0.9
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = pipeline.transfer(bare, TASK)  # the default segmenter falls back to geometry
    assert np.linalg.norm(res.c3d - ts.contact) < 0.03


# ---------------------------------------------------------------------------------- the fast correction path
def _tau_dev(a, b) -> float:
    n = min(len(a.tau), len(b.tau))
    return float(np.mean(np.linalg.norm(a.tau[:n] - b.tau[:n], axis=1)))


def test_fast_correction_lands_within_tolerance_of_the_full_override(scenes, pipeline, result):
    """The fast path (registry reuse / warm start / fewer points) gives the full override's contact and its
    trajectory: exactly where the handle frame sets the trajectory; where the ICP rotation does, no further
    from three full runs (open3d's subsample seeded 0, 1, 2) than 1 cm or than the full runs are from each
    other (on an off-handle click the full path itself flips between near-tied starts from one subsample to
    the next), for the default and the ICP-rotation pipelines."""
    import open3d as o3d

    from afford_studio.affordance.pipeline import TransferPipeline
    from afford_studio.perception.pointcloud import rotation_angle_deg

    ts = scenes[("cabinet", 1, 7)]
    u, v = np.round(ts.scene.world_to_pixel(ts.contact)).astype(int)
    obj = ts.scene.point_cloud(result.object_mask)
    off = obj[int(np.argmin(np.abs(np.linalg.norm(obj - ts.contact, axis=1) - 0.15)))]  # 15 cm from the handle
    icp_pipe = TransferPipeline(pipeline.memory, encoder=pipeline.encoder, featurizer=pipeline.static.featurizer,
                                rotation="icp", scale_mode="none")
    for pipe, base in ((pipeline, result), (icp_pipe, icp_pipe.transfer(ts.scene, TASK))):
        fast_chain = base.branch()
        rotations = set()
        for kw in ({"pixel": (u, v)}, {"contact": off}, {"pixel": (u + 2, v + 3)}):
            fulls = []
            for seed in range(3):
                o3d.utility.random.seed(seed)
                fulls.append(pipe.override(base.branch(), correction="full", **kw))
            fast = fast_chain = pipe.override(fast_chain, correction="fast", **kw)
            np.testing.assert_allclose(fast.c3d, fulls[0].c3d, atol=1e-9)
            np.testing.assert_allclose(fast.tau[0], fast.c3d, atol=1e-9)
            assert fulls[0].info["registration"]["path"] == "full"
            assert fast.info["registration"]["path"] in ("reused", "warm", "new part")
            rotations.add(fast.info["rotation"])
            if fast.info["rotation"] == "frame":  # the handle frame sets tau: ICP only reports its fitness
                assert _tau_dev(fast, fulls[0]) < 1e-9
            else:
                devs = [_tau_dev(fast, f) for f in fulls]
                spread = max(_tau_dev(f, g) for f in fulls for g in fulls)  # the full path against itself
                assert min(devs) <= max(0.01, spread), (kw, devs, spread, fast.info["registration"])
                if spread < 0.01:  # a well-posed registration: the fast one finds the same rotation
                    assert rotation_angle_deg(fast.R @ fulls[0].R.T) < 10.0
        assert "icp" in rotations  # the off-handle click exercised the ICP rotation in both pipelines
        # the ground truth's pixel again: the part registered two clicks ago is reused or warm-started, and
        # the trajectory is the ground truth's within the transfer's tolerance
        again = pipe.override(fast_chain, pixel=(u, v), correction="fast")
        assert again.info["registration"]["path"] in ("reused", "warm")
        assert np.linalg.norm(again.c3d - ts.contact) < 0.01
        assert np.mean(np.linalg.norm(again.tau - ts.trajectory, axis=1)) < 0.03


def test_correction_registry_is_per_transfer_and_per_source(scenes, pipeline, result):
    """A transfer starts its own registry (tied to its scene); overrides share it along the chain; a
    different source never reuses another source's registration; a result moved to another scene gets a
    fresh registry; a branch does not leak into its parent."""
    from dataclasses import replace

    ts = scenes[("cabinet", 1, 7)]
    chain = pipeline.transfer(ts.scene, TASK)  # a fresh chain: its registry holds its first part only
    assert len(chain._registry) == 1 and chain._registry is not result._registry
    n0 = len(chain._registry)
    o = pipeline.override(chain, contact=ts.contact)
    assert o._registry is chain._registry and len(o._registry) >= n0
    same = pipeline.override(o, contact=ts.contact)  # the identical part mask: reused, not re-registered
    assert same.info["registration"]["path"] == "reused"
    np.testing.assert_allclose(same.tau, o.tau, atol=1e-12)
    # the same part with another source: nothing of cabinet-1's is reused; then that source's own part is
    other = pipeline.override(o, contact=ts.contact, source="wall_cabinet-0")
    assert other.source.id == "wall_cabinet-0" and other.info["registration"]["path"] == "new part"
    again = pipeline.override(other, contact=ts.contact)
    assert again.source.id == "wall_cabinet-0" and again.info["registration"]["path"] == "reused"
    assert again.registration is other.registration and again.registration is not o.registration
    # a branch does not leak into its parent
    br = o.branch()
    pipeline.override(br, contact=ts.contact, source="microwave-0")
    assert len(br._registry) == len(o._registry) + 1
    # another scene's transfer has its own registry, holding only its own first part
    ts0 = scenes[("cabinet", 1, 0)]
    r0 = pipeline.transfer(ts0.scene, TASK)
    assert r0._registry is not result._registry and r0._registry.scene is ts0.scene and len(r0._registry) == 1
    assert r0.info["registration"]["path"] == "full"
    # a result without a registry (made elsewhere) starts an empty one: nothing to reuse
    bare = replace(o, _registry=None)
    m = pipeline.override(bare, contact=ts.contact)
    assert m.info["registration"]["path"] == "new part" and len(m._registry) == 1
    np.testing.assert_allclose(m.c3d, ts.contact, atol=1e-12)


def test_correction_setting_errors(pipeline, result):
    from afford_studio.affordance.pipeline import CorrectionSettings, TransferPipeline

    with pytest.raises(ValueError, match="correction must be 'fast', 'full' or a CorrectionSettings, got 'quick'"):
        pipeline.override(result, contact=result.c3d, correction="quick")
    with pytest.raises(ValueError, match="correction mode must be fast or full"):
        CorrectionSettings(mode="medium")
    with pytest.raises(ValueError, match="same_part_iou"):
        CorrectionSettings(same_part_iou=0.0)
    with pytest.raises(ValueError, match="max_points"):
        CorrectionSettings(max_points=10)
    with pytest.raises(ValueError, match="correction must be"):
        TransferPipeline(pipeline.memory, encoder=pipeline.encoder, featurizer=pipeline.static.featurizer,
                         correction=3)
