"""Studio, in process: a fake browser loads scenes, bad paths are refused, tabs are independent."""

from __future__ import annotations

import numpy as np
import pytest

from afford_studio.perception.rgbd import RGBDScene, save_scene
from tests.viser_client import FakeBrowser, wait_until
from web_panels.app import Studio
from web_panels.context import StudioConfig


def _synthetic_scene(offset=0.0):
    h, w = 60, 80
    K = np.array([[70.0, 0, w / 2], [0, 70.0, h / 2], [0, 0, 1]])
    T = np.eye(4)
    T[:3, 3] = [offset, 0, 1.0]
    depth = np.full((h, w), 0.8, np.float32)
    color = np.full((h, w, 3), 120, np.uint8)
    mask = np.zeros((h, w), np.uint8)
    mask[20:40, 30:50] = 255
    meta = {"task": "PullDrawer", "category": "synthetic", "seed": 1, "robot_qpos": [0, -0.785, 0, -2.356, 0, 1.571, 0.785, 0.04, 0.04]}
    return RGBDScene(color=color, depth=depth, K=K, cam_to_world=T, mask=mask, meta=meta)


@pytest.fixture()
def studio(tmp_path):
    cfg = StudioConfig(port=0, workspace=tmp_path / "ws", sessions_dir=tmp_path / "sessions")
    st = Studio(cfg)
    yield st
    st.stop()


def _tab(studio, browser):
    new = wait_until(lambda: sorted(set(studio.tabs) - getattr(browser, "_seen", set())), what="a tab")
    cid = new[0]
    browser._seen = {cid}
    return studio.wait_for_tab(cid)


def test_load_scene_and_refuse_paths_outside_roots(studio, tmp_path):
    save_scene(_synthetic_scene(), studio.config.scenes_dir / "a")
    b = FakeBrowser(studio.server.get_port())
    try:
        ctx = _tab(studio, b)
        panel = studio.panels[ctx.client.client_id]["scene"]
        b.set_value(panel.path, "scenes/a")
        wait_until(lambda: panel.path.value == "scenes/a", what="path text")
        b.click(panel.load_button)
        wait_until(lambda: ctx.state.scene is not None, what="scene loaded")
        assert ctx.state.session.task == "PullDrawer"
        assert ctx.state.scene_path.name == "a"
        wait_until(lambda: panel.robot is not None, what="Panda drawn at the scene joints")
        # escapes are refused, with a message, and the server stays up
        outside = tmp_path / "outside"
        save_scene(_synthetic_scene(), outside)
        for bad in (str(outside), "../../outside", "scenes/../../outside"):
            before = len(ctx.errors)
            b.set_value(panel.path, bad)
            wait_until(lambda: panel.path.value == bad, what="path text")
            b.click(panel.load_button)
            wait_until(lambda: len(ctx.errors) > before, what="error for " + bad)
            assert "outside the allowed folders" in ctx.errors[-1]
        assert ctx.state.scene_path.name == "a"
        # a malformed scene inside the roots gets a clear message naming the file
        (studio.config.scenes_dir / "broken").mkdir()
        (studio.config.scenes_dir / "broken" / "camera.json").write_text("{")
        before = len(ctx.errors)
        b.set_value(panel.path, "scenes/broken")
        wait_until(lambda: panel.path.value == "scenes/broken")
        b.click(panel.load_button)
        wait_until(lambda: len(ctx.errors) > before)
        assert "camera.json" in ctx.errors[-1] and "not valid JSON" in ctx.errors[-1]
    finally:
        b.close()


def test_two_tabs_keep_their_own_state(studio):
    save_scene(_synthetic_scene(0.0), studio.config.scenes_dir / "one")
    save_scene(_synthetic_scene(0.5), studio.config.scenes_dir / "two")
    b1 = FakeBrowser(studio.server.get_port())
    ctx1 = _tab(studio, b1)
    b2 = FakeBrowser(studio.server.get_port())
    b2._seen = {ctx1.client.client_id}
    ctx2 = _tab(studio, b2)
    try:
        p1 = studio.panels[ctx1.client.client_id]["scene"]
        p2 = studio.panels[ctx2.client.client_id]["scene"]
        b1.set_value(p1.path, "scenes/one")
        b2.set_value(p2.path, "scenes/two")
        wait_until(lambda: p1.path.value == "scenes/one" and p2.path.value == "scenes/two")
        b1.click(p1.load_button)
        b2.click(p2.load_button)
        wait_until(lambda: ctx1.state.scene is not None and ctx2.state.scene is not None)
        assert ctx1.state.scene_path.name == "one" and ctx2.state.scene_path.name == "two"
        assert ctx1.state.scene.cam_to_world[0, 3] == 0.0 and ctx2.state.scene.cam_to_world[0, 3] == 0.5
    finally:
        b1.close()
        b2.close()


def test_on_connect_default_never_replaces_a_scene_loaded_first(studio):
    """The default scene is set only while the tab has none: a user's first load is never overwritten."""
    save_scene(_synthetic_scene(), studio.config.scenes_dir / "mine")
    save_scene(_synthetic_scene(offset=0.5), studio.config.scenes_dir / "default")
    b = FakeBrowser(studio.server.get_port())
    try:
        ctx = _tab(studio, b)
        panel = studio.panels[ctx.client.client_id]["scene"]
        assert panel.load("scenes/mine") is not None
        assert panel.load_default(studio.config.scenes_dir / "default") is False
        assert ctx.state.scene_path.name == "mine"
        ctx.state.scene = None  # a tab with no scene yet takes the default
        assert panel.load_default(studio.config.scenes_dir / "default") is True
        assert ctx.state.scene_path.name == "default"
    finally:
        b.close()


def test_dropdown_value_outside_its_options_is_refused(studio):
    """viser accepts any string a client sends for a dropdown; the studio puts the first option back."""
    b = FakeBrowser(studio.server.get_port())
    try:
        ctx = _tab(studio, b)
        panel = studio.panels[ctx.client.client_id]["scene"]
        b.set_value(panel.level, "../../etc/passwd")
        wait_until(lambda: any("not an option" in e for e in ctx.errors), what="refusal")
        assert panel.level.value == "easy"
        b.set_value(panel.level, "hard")  # a real option still goes through
        wait_until(lambda: panel.level.value == "hard", what="valid choice")
    finally:
        b.close()
