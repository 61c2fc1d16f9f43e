"""Guidance in the 3D view: guided and unguided paths both drawn (wide under, thin on top), the rows guidance
acted on as rings threaded on the guided path with their own toggle, the guided-vs-unguided line true for
every case (g = 0 included), the robot at the samples' state, and "Samples" saying what it still needs."""

from __future__ import annotations

import numpy as np
import pytest

from tests.viser_client import settle, studio_tab_for, wait_until
from web_panels.samples_panel import difference_text
from web_panels.view import RING_RADIUS, SAMPLE_STYLE, path_rings


def test_rings_sit_on_the_path_normal_to_it():
    t = np.linspace(0, 1, 6)
    paths = np.stack([np.stack([0.5 + 0.2 * t, 0.1 * t, 0.4 + 0 * t], 1), np.stack([t, t, t], 1)])  # (2, 6, 3)
    rows = np.zeros((2, 6), bool)
    rows[0, 2] = rows[1, 0] = rows[1, 5] = True
    segs = path_rings(paths, rows, n=12)
    assert segs.shape == (3 * 12, 2, 3)
    for i, (b, k) in enumerate(zip(*np.nonzero(rows))):
        ring = segs[12 * i: 12 * (i + 1), 0].astype(float)  # the ring's points
        p = paths[b, k]
        np.testing.assert_allclose(np.linalg.norm(ring - p, axis=1), RING_RADIUS, atol=1e-6)
        tan = paths[b, min(k + 1, 5)] - paths[b, max(k - 1, 0)]
        assert np.abs((ring - p) @ (tan / np.linalg.norm(tan))).max() < 1e-6  # in the plane normal to the path
    assert path_rings(paths, np.zeros((2, 6), bool)).shape == (0, 2, 3)
    assert SAMPLE_STYLE["unguided"][0] > 2 * SAMPLE_STYLE["guided"][0]  # the wide one under, the thin on top


def test_difference_text_is_true_for_each_case():
    act = np.zeros((10, 4, 16), bool)
    assert difference_text({"identical": True, "max_diff_m": 0.0, "active_rows": act.tolist()}, 0.5).startswith(
        "identical (guidance never acted")
    act[3:, 0, 5] = True
    g0 = difference_text({"identical": False, "max_diff_m": 0.0123, "active_rows": act.tolist()}, 0.0)
    assert g0.startswith("g = 0: no pull toward the contact") and "12.3 mm" in g0 and "acted" not in g0
    on = difference_text({"identical": False, "max_diff_m": 0.0123, "active_rows": act.tolist()}, 0.5)
    assert on == "different: guidance acted on 1 row; the final paths differ by up to 12.3 mm"  # one row, 7 steps
    act[5, 2, 0] = True
    assert "acted on 2 rows" in difference_text({"max_diff_m": 0.01, "active_rows": act.tolist()}, 0.5)


@pytest.fixture()
def studio_tab(workspace, tiny_policy, tmp_path):
    with studio_tab_for(workspace, tmp_path / "sessions", autosave_s=3600) as tab:
        yield tab




@pytest.mark.slow  # a transfer, then samples of the tiny policy twice
def test_guided_unguided_and_rings_in_the_browser_scene_and_g0(studio_tab):
    st, b, ctx, panels = studio_tab
    wait_until(lambda: ctx.state.scene is not None, what="default scene")
    sp = panels["samples"]
    assert sp.info.content.startswith("*needs a transfer (Memory tab: Retrieve)")  # the checkpoint exists
    b.click(panels["memory"].retrieve_button)
    wait_until(lambda: ctx.state.transfer is not None, timeout=180, what="transfer")
    wait_until(lambda: sp.info.content.startswith("*ready"), what="samples ready")
    b.set_value(sp.theta, 0.5)
    wait_until(lambda: sp.theta.value == 0.5)
    b.click(sp.draw_button)
    wait_until(lambda: ctx.state.samples_view is not None or ctx.errors, timeout=180, what="samples")
    assert not ctx.errors, ctx.errors
    sv = ctx.state.samples_view
    acted = np.asarray(sv["active_rows"], bool)[: sv["step_shown"]].any(0)
    assert acted.any(), "guidance never acted with theta 0.5 m"
    settle(b, 0.5, 20.0)
    nodes = b.scene.under("/samples")
    assert b.scene.shown("/samples/unguided/paths") and b.scene.shown("/samples/guided/paths")
    assert nodes["/samples/guided/rings"]["n_points"] == 2 * 12 * int(acted.sum())  # 12 segments a ring
    assert "different: guidance acted on" in sp.info.content
    # the robot is drawn at the samples' state: the scene's start
    np.testing.assert_allclose(ctx.state.robot_q, ctx.state.scene.meta["robot_qpos"], atol=1e-9)
    # the rings have their own toggle; the paths stay
    b.set_value(sp.show_rings, False)
    wait_until(lambda: "/samples/guided/rings" not in b.scene.under("/samples"), what="rings hidden")
    assert b.scene.shown("/samples/guided/paths") and b.scene.shown("/samples/unguided/paths")
    b.set_value(sp.show_rings, True)
    wait_until(lambda: "/samples/guided/rings" in b.scene.under("/samples"), what="rings back")
    # g = 0: the line says what differs, not that guidance acted
    sp.live.value = False
    b.set_value(sp.rate, 0.0)
    wait_until(lambda: sp.rate.value == 0.0)
    before = ctx.state.samples_view
    b.click(sp.draw_button)
    wait_until(lambda: ctx.state.samples_view is not before or ctx.errors, timeout=180, what="samples at g = 0")
    assert not ctx.errors, ctx.errors
    wait_until(lambda: "g = 0" in sp.info.content, what="g = 0 line")
    assert "guidance acted" not in sp.info.content and "gate was open" in sp.info.content
