"""The correction path's pieces without rendering: the part registry (lookup by source and mask overlap,
replacement, eviction, branch copies) and a warm-started, reduced ICP recovering the rotation the full
multi-start ICP recovers."""

from __future__ import annotations

import numpy as np
import pytest

from afford_studio.affordance.dynamic import RegistrationResult, register_parts
from afford_studio.affordance.pipeline import CorrectionSettings, PartRegistry
from afford_studio.perception.pointcloud import rotation_about, rotation_angle_deg
from tests.test_transfer_dynamic import door_part


def _reg(tag: str) -> RegistrationResult:
    return RegistrationResult(R=np.eye(3), fitness=0.5, rmse=0.01, init=tag, scale_ratio=1.0, angle_deg=0.0)


def _mask(r0, r1, c0, c1, shape=(48, 64)):
    m = np.zeros(shape, dtype=bool)
    m[r0:r1, c0:c1] = True
    return m


def test_registry_lookup_by_source_and_overlap():
    reg = PartRegistry(scene=object())
    a, b = ("src-a", 1.0), ("src-b", 2.0)
    m = _mask(10, 30, 10, 30)
    reg.add(a, m, _reg("first"))
    hit, iou = reg.lookup(a, m)
    assert hit.init == "first" and iou == 1.0
    # another source never matches, whatever the mask
    assert reg.lookup(b, m) == (None, 0.0)
    # a shifted part: IoU of the two rectangles (20x20 overlapping 20x15)
    hit, iou = reg.lookup(a, _mask(10, 30, 15, 35))
    assert hit.init == "first" and iou == pytest.approx(300 / 500)
    # a disjoint part and an empty mask find nothing
    assert reg.lookup(a, _mask(35, 45, 40, 60)) == (None, 0.0)
    assert reg.lookup(a, np.zeros_like(m)) == (None, 0.0)
    # the best overlap wins; an identical mask replaces its entry instead of adding one
    reg.add(a, _mask(10, 30, 14, 34), _reg("second"))
    assert reg.lookup(a, _mask(10, 30, 15, 35))[0].init == "second"
    reg.add(a, m, _reg("first again"))
    assert len(reg) == 2 and reg.lookup(a, m)[0].init == "first again"
    reg.add(a, np.zeros_like(m), _reg("empty"))  # nothing to register
    assert len(reg) == 2


def test_registry_evicts_oldest_and_branch_copies_are_independent():
    reg = PartRegistry(scene=object(), max_parts=3)
    key = ("src", 0.0)
    for i in range(5):
        reg.add(key, _mask(0, 4, 10 * i, 10 * i + 5), _reg(f"p{i}"))
    assert len(reg) == 3
    assert reg.lookup(key, _mask(0, 4, 0, 5)) == (None, 0.0)  # p0 evicted
    assert reg.lookup(key, _mask(0, 4, 40, 45))[0].init == "p4"
    cp = reg.copy()
    cp.add(key, _mask(20, 24, 0, 5), _reg("only in the copy"))
    assert len(cp) == 3 and len(reg) == 3
    assert reg.lookup(key, _mask(20, 24, 0, 5)) == (None, 0.0)
    assert cp.scene is reg.scene


def test_correction_settings_resolve():
    d = CorrectionSettings()
    assert CorrectionSettings.of(None, d) is d and CorrectionSettings.of("fast", d) is d
    full = CorrectionSettings.of("full", d)
    assert full.mode == "full" and full.max_points == d.max_points
    custom = CorrectionSettings(max_points=300)
    assert CorrectionSettings.of(custom, d) is custom
    with pytest.raises(ValueError, match="got 'slow'"):
        CorrectionSettings.of("slow", d)
    with pytest.raises(ValueError, match="warm threshold"):
        CorrectionSettings(warm_thresholds=())


def test_warm_started_reduced_icp_recovers_the_full_rotation():
    """From the full registration's R of a nearly identical part (a re-segmented click on the same part), one
    start with the correction's points and schedule recovers the same rotation."""
    import open3d as o3d

    src = door_part()
    R = rotation_about([0.2, 0.1, 1.0], np.deg2rad(25))
    rng = np.random.default_rng(3)
    tgt = door_part(seed=1) @ R.T + rng.normal(0, 0.001, (len(src), 3))
    o3d.utility.random.seed(0)  # the full path's subsample
    full = register_parts(src, tgt)
    assert rotation_angle_deg(full.R @ R.T) < 2.0
    c = CorrectionSettings()
    for k in range(3):  # the same part, re-segmented three ways (10 % of the points differ)
        tgt2 = tgt[np.random.default_rng(k).random(len(tgt)) > 0.1]
        warm = register_parts(src, tgt2, inits=(), extra_starts=[("warm", full.R)], thresholds=c.warm_thresholds,
                              max_iter=c.max_iter, max_points=c.max_points, lean=True)
        assert warm.init == "warm" and len(warm.candidates) == 1
        assert rotation_angle_deg(warm.R @ R.T) < 2.5 and rotation_angle_deg(warm.R @ full.R.T) < 2.5
        assert warm.fitness > 0.7


def test_lean_preparation_gives_the_same_registration():
    """Normals only on the downsampled target (``lean``) register exactly as the default preparation does
    (no random subsampling here: every source point is kept)."""
    src = door_part()
    R = rotation_about([0.0, 0.3, 1.0], np.deg2rad(15))
    tgt = door_part(seed=2) @ R.T
    a = register_parts(src, tgt, max_points=10**6)
    b = register_parts(src, tgt, max_points=10**6, lean=True)
    assert a.init == b.init
    np.testing.assert_allclose(b.R, a.R, atol=1e-6)
    assert b.fitness == pytest.approx(a.fitness, abs=1e-6)


def test_lean_registration_is_repeatable_when_subsampled():
    """Above ``max_points`` the lean path's source subsample is seeded: the same call, the same R."""
    src = door_part(n=6000)
    tgt = door_part(seed=4, n=6000) @ rotation_about([0, 0, 1.0], np.deg2rad(10)).T
    a = register_parts(src, tgt, max_points=300, max_iter=10, lean=True)
    b = register_parts(src, tgt, max_points=300, max_iter=10, lean=True)
    np.testing.assert_allclose(a.R, b.R, atol=1e-9)  # (open3d's sums may differ in the last bit)
    assert a.fitness == pytest.approx(b.fitness, abs=1e-9) and rotation_angle_deg(a.R @ rotation_about([0, 0, 1.0], np.deg2rad(10)).T) < 3.0


def test_pipeline_default_correction_follows_its_rotation():
    """Fast corrections where the handle frame sets R; full ones for the ICP rotation (test-set finding)."""
    from afford_studio.affordance.pipeline import TransferPipeline

    class _Stub:  # no models needed for the settings
        name = "stub"

    fast = TransferPipeline(None, encoder=_Stub(), featurizer=_Stub())
    icp = TransferPipeline(None, encoder=_Stub(), featurizer=_Stub(), rotation="icp")
    assert fast.correction.mode == "fast" and icp.correction.mode == "full"
    assert CorrectionSettings.of("fast", icp.correction).mode == "fast"
    assert TransferPipeline(None, encoder=_Stub(), featurizer=_Stub(), rotation="icp",
                            correction="fast").correction.mode == "fast"
    assert fast.describe()["correction"]["max_points"] == 250
