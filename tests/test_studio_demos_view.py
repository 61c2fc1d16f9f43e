"""The Demos tab's bounds and view: the sliders stop at the store's last episode and frame (a value past them
is put back with a message, never an IndexError), a workspace without a store names `afford-studio collect`,
a demo is drawn in its own node with the tab's scene hidden (and back when the toggle is off), and stored
numbers are rounded."""

from __future__ import annotations

import numpy as np
import pytest

from afford_studio.perception.rgbd import save_scene
from tests.test_studio_demos import _store
from tests.test_studio_scene import _synthetic_scene
from tests.viser_client import FakeBrowser, settle, wait_until
from web_panels.demos_panel import number_text


def _studio(ws, tmp_path):
    from web_panels.app import Studio
    from web_panels.context import StudioConfig

    st = Studio(StudioConfig(port=0, workspace=ws, sessions_dir=tmp_path / "sessions", autosave_s=3600))
    b = FakeBrowser(st.server.get_port())
    cid = wait_until(lambda: sorted(st.tabs), what="tab")[0]
    return st, b, st.wait_for_tab(cid), st.panels[cid]




@pytest.fixture()
def one_episode(tmp_path):
    ws = tmp_path / "ws"
    _store(ws / "demos" / "two.zarr", [5, 3])
    save_scene(_synthetic_scene(), ws / "scenes" / "mine")
    st, b, ctx, panels = _studio(ws, tmp_path)
    yield st, b, ctx, panels
    b.close()
    st.stop()


def test_sliders_stop_at_the_store_and_the_demo_hides_the_scene(one_episode):
    st, b, ctx, panels = one_episode
    sp, dp = panels["scene"], panels["demos"]
    b.set_value(sp.path, "scenes/mine")
    wait_until(lambda: sp.path.value == "scenes/mine")
    b.click(sp.load_button)
    wait_until(lambda: ctx.state.scene is not None, what="scene")
    settle(b)
    assert b.scene.shown("/scene/cloud")
    q_tab = list(ctx.state.robot_q)
    b.click(dp.open_button)
    wait_until(lambda: dp.ep is not None, what="episode shown")
    assert "2 episodes, 8 frames" in dp.summary.content and dp.episode.max == 1
    wait_until(lambda: "episode **0**" in dp.details.content, what="episode 0 drawn")
    b.set_value(dp.episode, 2)  # one past the last episode (a client may send any value)
    wait_until(lambda: ("Episode", 2) in dp.clamped, what="episode 2 refused")
    wait_until(lambda: dp.episode.value == 1 and "episode **1**" in dp.details.content, what="the last episode shown")
    assert not [e for e in ctx.errors if "IndexError" in e or "failed" in e], ctx.errors
    b.set_value(dp.frame, 7)  # past the last frame (2)
    wait_until(lambda: ("Frame", 7) in dp.clamped and dp.frame.value == 2 and "frame 2" in dp.details.content,
               what="frame clamped")
    # the demo in its own node, the tab's scene hidden, the robot at the demo's joints, the tab's state untouched
    settle(b)
    assert b.scene.shown("/demos/cloud") and not b.scene.shown("/scene/cloud")
    np.testing.assert_allclose(ctx.view.demo_q, dp.ep["state"][2][:9], atol=1e-6)
    assert ctx.state.robot_q == q_tab
    # the toggle off: the scene back, the demo hidden
    b.set_value(dp.show_demo, False)
    wait_until(lambda: not dp.show_demo.value)
    settle(b)
    assert b.scene.shown("/scene/cloud") and not b.scene.shown("/demos/cloud")
    assert not ctx.view.demo_active


def test_no_store_names_collect_and_numbers_are_rounded(tmp_path):
    st, b, ctx, panels = _studio(tmp_path / "empty", tmp_path)
    try:
        text = panels["demos"].summary.content
        assert "no demonstration store" in text and "afford-studio collect --task OpenDoor" in text
    finally:
        b.close()
        st.stop()
    assert number_text(0.54321987654321) == "0.543" and number_text(7) == "7" and number_text("cab-1") == "cab-1"
