"""Sessions that never lose work: named sessions vs per-tab drafts, orphan temp files, rename/delete, a bad
session leaves the tab untouched, and two tabs autosaving at once (driven over the websocket)."""

from __future__ import annotations

import json
import os
import time

import numpy as np
import pytest

from afford_studio.perception.rgbd import save_scene
from tests.test_studio_scene import _synthetic_scene
from tests.viser_client import FakeBrowser, wait_until
from web_panels.app import Studio
from web_panels.context import StudioConfig
from web_panels.sessions import SessionError, SessionStore, StudioSession


def test_store_named_drafts_orphans_rename_delete(tmp_path):
    folder = tmp_path / "sessions"
    (folder / ".autosave").mkdir(parents=True)
    old_tmp = folder / ".fix.json.abcd1234.tmp"
    old_tmp.write_text("{half")
    os.utime(old_tmp, (time.time() - 120, time.time() - 120))
    fresh_tmp = folder / ".other.json.efgh5678.tmp"  # maybe a save in flight in another process
    fresh_tmp.write_text("{")
    foreign = folder / "notes.tmp"  # not a name this module creates
    foreign.write_text("mine")
    store = SessionStore(folder)
    assert store.removed_orphans == [old_tmp] and fresh_tmp.exists() and foreign.exists()

    s = StudioSession(scene_path="scenes/a", task="OpenDoor", source_entry="e1", contact_override=[0.1, 0.2, 0.3])
    store.save(s, "fix")
    store.save_draft(StudioSession(scene_path="scenes/b", task="PullDrawer"), "tab-1")
    assert store.names() == ["fix"]  # drafts are not named sessions
    assert store.load("fix").contact_override == [0.1, 0.2, 0.3]
    assert [d.tab_id for d in store.drafts()] == ["tab-1"]
    assert store.drafts(exclude={"tab-1"}) == []
    store.rename("fix", "fix2")
    assert store.names() == ["fix2"] and store.load("fix2").name == "fix2"
    store.save(s, "other")
    with pytest.raises(SessionError, match="exists already"):
        store.rename("fix2", "other")
    store.delete("other")
    assert store.names() == ["fix2"]
    with pytest.raises(SessionError, match="session name"):
        store.path("../escape")
    with pytest.raises(SessionError, match="missing"):
        store.delete("nothing")
    (folder / "bad.json").write_text(json.dumps({"task": "Fly"}))
    with pytest.raises(SessionError, match="bad.json.*task 'Fly'"):
        store.load("bad")


@pytest.fixture()
def two_tab_studio(tmp_path):
    cfg = StudioConfig(port=0, workspace=tmp_path / "ws", autosave_s=0.2)
    save_scene(_synthetic_scene(0.0), cfg.scenes_dir / "one")
    save_scene(_synthetic_scene(0.5), cfg.scenes_dir / "two")
    st = Studio(cfg)
    yield st
    st.stop()


def _new_tab(studio, seen):
    cid = wait_until(lambda: sorted(set(studio.tabs) - seen), what="a tab")[0]
    seen.add(cid)
    return studio.wait_for_tab(cid), studio.panels[cid]


def test_two_tabs_autosave_without_losing_work(two_tab_studio):
    st = two_tab_studio
    assert st.config.sessions_dir == st.config.workspace / "sessions"  # sessions belong to the workspace
    seen: set = set()
    b1 = FakeBrowser(st.server.get_port())
    ctx1, p1 = _new_tab(st, seen)
    b2 = FakeBrowser(st.server.get_port())
    ctx2, p2 = _new_tab(st, seen)
    try:
        for b, p, name in ((b1, p1, "scenes/one"), (b2, p2, "scenes/two")):
            b.set_value(p["scene"].path, name)
        wait_until(lambda: p1["scene"].path.value == "scenes/one" and p2["scene"].path.value == "scenes/two")
        b1.click(p1["scene"].load_button)
        b2.click(p2["scene"].load_button)
        wait_until(lambda: ctx1.state.scene is not None and ctx2.state.scene is not None, what="both scenes")
        # tab 1 saves a named session, then goes on working; autosave must not touch the named file
        b1.set_value(p1["session"].name, "drawer-fix")
        wait_until(lambda: p1["session"].name.value == "drawer-fix")
        b1.click(p1["session"].save_button)
        named = st.config.sessions_dir / "drawer-fix.json"
        wait_until(named.exists, what="named session")
        wait_until(lambda: "drawer-fix" in p1["session"].known.options and "saved" in p1["session"].info.content)
        before = named.read_bytes()
        # both tabs change their state (different task choices) and autosave runs for a while
        b1.set_value(p1["scene"].task, "OpenDoor")
        b2.set_value(p2["scene"].task, "PullDrawer")
        wait_until(lambda: ctx1.state.session.task == "OpenDoor" and ctx2.state.session.task == "PullDrawer")
        d1 = st.sessions.draft_path(ctx1.tab_id)
        d2 = st.sessions.draft_path(ctx2.tab_id)
        wait_until(lambda: d1.exists() and d2.exists() and json.loads(d1.read_text())["task"] == "OpenDoor"
                   and json.loads(d2.read_text())["task"] == "PullDrawer", what="both drafts")
        time.sleep(1.0)  # several autosave periods
        assert named.read_bytes() == before  # a named session is written only by Save
        j1, j2 = json.loads(d1.read_text()), json.loads(d2.read_text())
        assert j1["scene_path"] == "scenes/one" and j1["task"] == "OpenDoor"
        assert j2["scene_path"] == "scenes/two" and j2["task"] == "PullDrawer"
        assert not ctx1.errors and not ctx2.errors, (ctx1.errors, ctx2.errors)
    finally:
        b1.close()
    # tab 1 "reloads": the page reconnects as a new tab, which offers tab 1's draft and restores it whole
    wait_until(lambda: ctx1.tab_id not in st.live_tab_ids(), what="tab 1 gone")
    b3 = FakeBrowser(st.server.get_port())
    try:
        ctx3, p3 = _new_tab(st, seen)
        sp = p3["session"]
        assert sp.draft is not None and sp.draft.tab_id == ctx1.tab_id  # not tab 2's, which is still open
        assert sp.restore_button.visible
        b3.click(sp.restore_button)
        # restored = the restore job finished (its scene lands first, the session right after it)
        wait_until(lambda: ("Restore session" in ctx3.jobs and ctx3.jobs["Restore session"].done()) or ctx3.errors,
                   timeout=60, what="draft restored")
        assert not ctx3.errors, ctx3.errors
        assert ctx3.state.scene_path.name == "one" and ctx3.state.session.task == "OpenDoor"
        # the dropdown is set after the scene lands (set_scene), so on a loaded machine it can lag the state
        wait_until(lambda: p3["scene"].task.value == "OpenDoor", what="the task dropdown restored")
        wait_until(lambda: not d1.exists(), what="old draft handed over")
        assert json.loads(d2.read_text())["task"] == "PullDrawer"  # tab 2's draft untouched
    finally:
        b3.close()
        b2.close()


def test_bad_session_changes_nothing(two_tab_studio):
    st = two_tab_studio
    b = FakeBrowser(st.server.get_port())
    try:
        ctx, p = _new_tab(st, set())
        b.set_value(p["scene"].path, "scenes/two")
        wait_until(lambda: p["scene"].path.value == "scenes/two")
        b.click(p["scene"].load_button)
        wait_until(lambda: ctx.state.scene is not None)
        st.sessions.save(StudioSession(scene_path="scenes/one", task="OpenDoor", source_entry="no-such-entry"), "ghost")
        p["session"].refresh()
        b.set_value(p["session"].known, "ghost")
        wait_until(lambda: p["session"].known.value == "ghost")
        n = len(ctx.errors)
        b.click(p["session"].load_button)
        wait_until(lambda: len(ctx.errors) > n, what="one clear message")
        assert "no-such-entry" in ctx.errors[-1] and "not in the memory" in ctx.errors[-1] and "nothing was changed" in ctx.errors[-1]
        assert ctx.state.scene_path.name == "two" and len(ctx.errors) == n + 1
        assert np.isclose(ctx.state.scene.cam_to_world[0, 3], 0.5)
    finally:
        b.close()
