"""transfer-bench metrics on hand-made cases with known answers: the wrong-part rule, the Wilson interval,
median / p90 / mean errors, the rates, the per-stage times, the targets check, the seed protocol."""

from __future__ import annotations

import numpy as np
import pytest

from afford_studio.affordance.bench import (PartTruth, _metrics, meets_targets, wilson_interval, wrong_part)


def _box(name, center, size=(0.12, 0.02, 0.03), kind="drawer"):
    return PartTruth(name, kind, np.asarray(center, float), np.eye(3), np.asarray(size, float), np.asarray(center, float))


PARTS = [_box("top", [0.6, 0.0, 0.5]), _box("bottom", [0.6, 0.0, 0.3])]


def test_box_distance_is_zero_inside_and_euclidean_outside():
    p = PARTS[0]
    assert p.distance([0.6, 0.0, 0.5]) == 0.0
    assert p.distance([0.6 + 0.06, 0.0, 0.5]) == 0.0  # on the box face (half size 0.06)
    assert p.distance([0.6 + 0.06 + 0.03, 0.0, 0.5 + 0.015 + 0.04]) == pytest.approx(0.05)  # 3-4-5


def test_wrong_part_rule():
    # on the target handle
    assert wrong_part(np.array([0.6, 0.0, 0.5]), PARTS, "top") == (False, 0.0, "top")
    # on the other handle: nearer another part's handle than the target's
    w, d, near = wrong_part(np.array([0.6, 0.0, 0.3]), PARTS, "top")
    assert w and near == "bottom" and d == pytest.approx(0.2 - 0.015)
    # between the two but nearer the target, within 5 cm of it: right part
    w, d, near = wrong_part(np.array([0.6, 0.0, 0.45]), PARTS, "top")
    assert not w and d == pytest.approx(0.035) and near == "top"
    # nearer the target but more than 5 cm from its handle: wrong part
    w, d, _ = wrong_part(np.array([0.6, -0.07, 0.5]), PARTS, "top")
    assert w and d == pytest.approx(0.06)
    with pytest.raises(KeyError, match="target part 'side'"):
        wrong_part(np.zeros(3), PARTS, "side")


def test_wilson_interval_known_values():
    lo, hi = wilson_interval(0, 30)
    assert lo == 0.0 and hi == pytest.approx(0.1135, abs=1e-4)
    lo, hi = wilson_interval(5, 10)  # symmetric around 0.5
    assert lo == pytest.approx(0.2366, abs=1e-4) and hi == pytest.approx(0.7634, abs=1e-4)
    lo, hi = wilson_interval(30, 30)
    assert hi == 1.0 and lo == pytest.approx(1 - 0.1135, abs=1e-4)
    assert wilson_interval(0, 0) == (0.0, 1.0)


def _row(ce, te, wrong, same_cat=True, same_inst=False, amb=False, t=(0.5, 0.1)):
    return {"contact_err_cm": ce, "traj_err_cm": te, "wrong_part": wrong, "same_category": same_cat,
            "same_instance": same_inst, "ambiguous": amb, "timings": {"total": t[0], "static": t[1]}}


def test_split_metrics_known_answer():
    # contact errors 1..10 cm: median 5.5, p90 (linear) 9.1, mean 5.5; trajectory 2 cm everywhere but one 12
    rows = [_row(float(i), 12.0 if i == 10 else 2.0, wrong=(i == 10), same_cat=(i % 2 == 0), same_inst=(i == 1),
                 amb=(i <= 3), t=(0.1 * i, 0.2)) for i in range(1, 11)]
    m = _metrics(rows)
    assert m["n"] == 10
    assert m["contact_err_cm_median"] == pytest.approx(5.5)
    assert m["contact_err_cm_p90"] == pytest.approx(9.1)
    assert m["contact_err_cm_mean"] == pytest.approx(5.5)
    assert m["traj_err_cm_mean"] == pytest.approx(3.0)
    assert m["traj_err_cm_median"] == pytest.approx(2.0)
    assert m["wrong_part"] == 1 and m["wrong_part_rate"] == pytest.approx(0.1)
    assert m["wrong_part_wilson95"] == pytest.approx(list(wilson_interval(1, 10)))
    assert m["retrieval_same_category_rate"] == pytest.approx(0.5)
    assert m["retrieval_same_instance_rate"] == pytest.approx(0.1)
    assert m["ambiguous_rate"] == pytest.approx(0.3)
    assert m["timing_s"]["total"] == pytest.approx(0.55) and m["timing_s_median"]["total"] == pytest.approx(0.55)
    assert m["timing_s"]["static"] == pytest.approx(0.2)
    assert _metrics([]) == {"n": 0}


def test_meets_targets_needs_all_three():
    ok = {"n": 30, "contact_err_cm_median": 1.0, "traj_err_cm_mean": 2.0, "wrong_part_rate": 0.0}
    assert meets_targets("seen_instance", ok)
    assert not meets_targets("seen_instance", {**ok, "contact_err_cm_median": 2.5})
    assert meets_targets("unseen_instance", {**ok, "contact_err_cm_median": 2.5})
    assert not meets_targets("unseen_category", {**ok, "traj_err_cm_mean": 8.5})
    assert not meets_targets("unseen_category", {**ok, "wrong_part_rate": 2 / 30})  # 6.7 % > 5 %
    assert meets_targets("unseen_category", {**ok, "wrong_part_rate": 1 / 30})


def test_dev_and_test_seed_ranges_are_disjoint():
    from afford_studio.affordance.bench import bench_jobs

    jd = bench_jobs("PullDrawer", set_name="dev", instances=15)
    jt = bench_jobs("PullDrawer", set_name="test", instances=15)
    for objs, _, jobs in (jd, jt):
        assert {s: sum(1 for j in jobs if j[0] == s) for s in ("seen_instance", "unseen_instance", "unseen_category")} \
            == {"seen_instance": 30, "unseen_instance": 30, "unseen_category": 30}
        assert len({j[-1] for j in jobs}) == len(jobs)  # no two scenes share a pose draw
    new = lambda o: {(c, s) for k in ("unseen_instance", "unseen_category") for c, s, _ in o[k]}
    assert not new(jd[0]) & new(jt[0])
    assert all(10_000 <= s < 11_000 for _, s in new(jd[0])) and all(20_000 <= s < 21_000 for _, s in new(jt[0]))
    assert not {j[-1] for j in jd[2]} & {j[-1] for j in jt[2]}
    assert jd[1] == jt[1]  # the same memory for both sets
    assert not {j[-1] for j in jd[1]} & ({j[-1] for j in jd[2]} | {j[-1] for j in jt[2]})
    with pytest.raises(ValueError, match="unknown seed set 'val'"):
        from afford_studio.assets.splits import benchmark_instances

        benchmark_instances("PullDrawer", "unseen_instance", "val", 3)


def _click(kind, full_err, fast_err, dev, t_full=0.2, t_fast=0.05, path="warm", split="seen_instance"):
    return {"key": "k", "split": split, "click": kind, "index": 0, "modes": {
        "full": {"contact_err_cm": 0.5, "traj_err_cm": full_err, "time_s": t_full, "icp_s": 0.15, "fitness": 0.9,
                 "path": "full", "rotation": "frame"},
        "fast": {"contact_err_cm": 0.5, "traj_err_cm": fast_err, "time_s": t_fast, "icp_s": 0.03, "fitness": 0.9,
                 "path": path, "rotation": "frame", "tau_dev_cm": dev, "rot_dev_deg": 10 * dev}}}


def test_override_metrics_known_answer():
    from afford_studio.affordance.bench import override_metrics

    rows = [_click("gt", 2.0, 2.0, 0.0), _click("near_gt", 3.0, 4.0, 1.0, path="reused"),
            _click("random", 9.0, 1.0, 5.0, t_fast=0.1, path="new part")]
    rows[2]["full_repeat"] = {"tau_dev_cm": 4.0, "rot_dev_deg": 2.0, "traj_err_cm": 9.0}
    m = override_metrics(rows)
    assert m["n_clicks"] == 3 and m["n_gt_clicks"] == 2
    full, fast = m["modes"]["full"], m["modes"]["fast"]
    # errors against the ground truth come from the gt / near_gt clicks only (the random click has none)
    assert full["traj_err_cm_mean"] == pytest.approx(2.5) and fast["traj_err_cm_mean"] == pytest.approx(3.0)
    assert fast["traj_err_diff_vs_full_cm_mean"] == pytest.approx(0.5)
    lo, hi = fast["traj_err_diff_vs_full_cm_ci95"]
    assert 0.0 <= lo <= 0.5 <= hi <= 1.0  # bootstrap over the paired differences {0, 1}
    # deviation from full and times over every click
    assert fast["tau_dev_vs_full_cm_median"] == pytest.approx(1.0)
    assert fast["tau_dev_vs_full_cm_max"] == pytest.approx(5.0)
    assert fast["tau_dev_vs_full_cm_random_median"] == pytest.approx(5.0)
    assert fast["time_s_median"] == pytest.approx(0.05) and fast["time_ratio_vs_full_median"] == pytest.approx(0.25)
    assert fast["paths"] == {"warm": 1, "reused": 1, "new part": 1} and full["paths"] == {"full": 3}
    assert m["full_repeat"] == {"n": 1, "tau_dev_cm_median": 4.0, "tau_dev_cm_p90": 4.0, "tau_dev_cm_max": 4.0,
                                "rot_dev_deg_median": 2.0}
    # a repeat on a ground-truth click also gives the paired noise floor of the trajectory error
    rows[0]["full_repeat"] = {"tau_dev_cm": 0.0, "rot_dev_deg": 0.0, "traj_err_cm": 2.75}
    m = override_metrics(rows)
    assert m["full_repeat"]["n"] == 2 and m["full_repeat"]["traj_err_diff_vs_full_cm_mean"] == pytest.approx(0.75)
    assert override_metrics([]) == {"n_clicks": 0}


def test_part_truths_follow_a_part_that_starts_open():
    """A CloseDrawer scene's drawer starts pulled out: its truth (handle box, contact) moves with the opening,
    so the contact on the open drawer's handle is the right part, and the closed-drawer truth would call it
    wrong."""
    from afford_studio.affordance.bench import part_truths, wrong_part
    from afford_studio.assets.catalog import get_asset

    asset = get_asset("drawer_cabinet", 0)
    name, p = next((n, q) for n, q in asset.parts.items() if q.kind == "drawer")
    pose = np.eye(4)
    pose[:3, 3] = [0.7, 0.05, 0.0]
    closed = {t.name: t for t in part_truths(asset, pose)}
    opened = {t.name: t for t in part_truths(asset, pose, {name: 0.2})}
    shift = pose[:3, :3] @ (np.asarray(p.axis) * 0.2)
    np.testing.assert_allclose(opened[name].contact, closed[name].contact + shift, atol=1e-9)
    for other in set(closed) - {name}:  # the other parts stay closed
        np.testing.assert_allclose(opened[other].contact, closed[other].contact)
    c = opened[name].contact
    assert not wrong_part(c, list(opened.values()), name)[0]
    assert wrong_part(c, list(closed.values()), name)[0]
