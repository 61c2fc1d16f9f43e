"""No session is overwritten or deleted without consent: saving over a name that holds another tab's session
asks (Overwrite / Cancel), as rename refuses; delete asks and moves the file to the trash, from where it comes
back; drafts say whose tab, how old and which scene, and old ones expire."""

from __future__ import annotations

import json
import os
import time

import pytest

from afford_studio.perception.rgbd import save_scene
from tests.test_studio_scene import _synthetic_scene
from tests.viser_client import FakeBrowser, wait_until
from web_panels.app import Studio
from web_panels.context import StudioConfig
from web_panels.sessions import SessionError, SessionExists, SessionStore, StudioSession, describe_draft


def test_store_save_refuses_an_existing_name_unless_told_or_its_own(tmp_path):
    store = SessionStore(tmp_path / "s")
    store.save(StudioSession(scene_path="scenes/a", task="OpenDoor"), "fix")
    first = store.path("fix").read_bytes()
    with pytest.raises(SessionExists, match=r"fix.json: a session named 'fix' exists already"):
        store.save(StudioSession(scene_path="scenes/b"), "fix")
    assert store.path("fix").read_bytes() == first
    mine = store.stamp("fix")
    store.save(StudioSession(scene_path="scenes/c"), "fix", mine=mine)  # the file this caller wrote: no question
    assert store.load("fix").scene_path == "scenes/c"
    with pytest.raises(SessionExists):  # the stamp it had is stale now
        store.save(StudioSession(scene_path="scenes/d"), "fix", mine=mine)
    store.save(StudioSession(scene_path="scenes/e"), "fix", overwrite=True)
    assert store.load("fix").scene_path == "scenes/e"
    store.save(StudioSession(), "other")
    with pytest.raises(SessionExists, match="exists already"):  # rename agrees with save
        store.rename("fix", "other")


def test_delete_moves_to_the_trash_and_undelete_brings_it_back(tmp_path):
    store = SessionStore(tmp_path / "s")
    store.save(StudioSession(scene_path="scenes/a", task="OpenDoor", contact_override=[0.1, 0.2, 0.3]), "fix")
    before = store.path("fix").read_bytes()
    trashed = store.delete("fix")
    assert not store.path("fix").exists() and store.names() == []
    assert trashed.parent == store.trash_dir and trashed.read_bytes() == before
    assert [n for n, _ in store.trashed()] == ["fix"]
    store.undelete("fix")
    assert store.path("fix").read_bytes() == before and store.trashed() == []
    store.delete("fix")
    store.save(StudioSession(), "fix")  # a new session under the name meanwhile
    with pytest.raises(SessionExists, match="exists again"):
        store.undelete("fix")
    with pytest.raises(SessionError, match="no deleted session named 'nothing'"):
        store.undelete("nothing")
    # old trash expires; files of other names in the trash are never touched
    old = store.trashed("fix")[0][1]
    os.utime(old, (time.time() - 40 * 86400,) * 2)
    foreign = store.trash_dir / "notes.txt"
    foreign.write_text("mine")
    store2 = SessionStore(tmp_path / "s")
    assert store2.expired_trash == [old] and foreign.exists()


def test_drafts_say_whose_how_old_and_which_scene_and_expire(tmp_path):
    folder = tmp_path / "s"
    store = SessionStore(folder)
    store.save_draft(StudioSession(scene_path="scenes/one", task="OpenDoor"), "dead-7")
    store.save_draft(StudioSession(scene_path="scenes/two"), "ancient-3")
    now = time.time()
    os.utime(store.draft_path("dead-7"), (now - 50 * 60,) * 2)
    os.utime(store.draft_path("ancient-3"), (now - 8 * 86400,) * 2)
    (store.drafts_dir / "keep.txt").write_text("not a draft")
    store = SessionStore(folder)
    assert store.expired_drafts == [store.draft_path("ancient-3")]
    assert (store.drafts_dir / "keep.txt").exists()
    (d,) = store.drafts()
    text = describe_draft(d, now=now)
    assert text.startswith("tab dead-7 (closed) · 50 min ago · scene one · OpenDoor")


@pytest.fixture()
def studio(tmp_path):
    cfg = StudioConfig(port=0, workspace=tmp_path / "ws", autosave_s=3600)
    save_scene(_synthetic_scene(0.0), cfg.scenes_dir / "one")
    save_scene(_synthetic_scene(0.5), cfg.scenes_dir / "two")
    st = Studio(cfg)
    yield st
    st.stop()


def _tab(studio, seen):
    cid = wait_until(lambda: sorted(set(studio.tabs) - seen), what="a tab")[0]
    seen.add(cid)
    return studio.wait_for_tab(cid), studio.panels[cid]


def _load(b, p, ctx, folder):
    b.set_value(p["scene"].path, folder)
    wait_until(lambda: p["scene"].path.value == folder)
    b.click(p["scene"].load_button)
    wait_until(lambda: ctx.state.scene_path is not None and ctx.state.scene_path.name == folder.split("/")[-1])


def _save(b, p, name):
    sp = p["session"]
    b.set_value(sp.name, name)
    wait_until(lambda: sp.name.value == name)
    sp.info.content = ""
    b.click(sp.save_button)


def test_a_second_tab_saving_under_an_existing_name_is_asked_and_delete_asks_and_undoes(studio):
    seen: set = set()
    b1 = FakeBrowser(studio.server.get_port())
    ctx1, p1 = _tab(studio, seen)
    b2 = FakeBrowser(studio.server.get_port())
    ctx2, p2 = _tab(studio, seen)
    path = studio.config.sessions_dir / "shared.json"
    try:
        _load(b1, p1, ctx1, "scenes/one")
        _load(b2, p2, ctx2, "scenes/two")
        s1, s2 = p1["session"], p2["session"]
        _save(b1, p1, "shared")
        wait_until(lambda: "saved" in s1.info.content, what="tab 1 saved")
        first = path.read_bytes()
        _save(b1, p1, "shared")  # tab 1 again over its own file: no question
        wait_until(lambda: "saved" in s1.info.content, what="tab 1 saved again")
        assert s1.dialog is None
        first = path.read_bytes()

        # tab 2 under the same name: a dialog, the file untouched; Cancel keeps it so
        _save(b2, p2, "shared")
        wait_until(lambda: s2.dialog is not None, what="overwrite dialog")
        kind, name, yes, no, _ = s2.dialog
        assert (kind, name) == ("overwrite", "shared")
        time.sleep(0.3)
        assert path.read_bytes() == first
        b2.click(no)
        wait_until(lambda: s2.dialog is None, what="dialog closed")
        assert path.read_bytes() == first and json.loads(first)["scene_path"] == "scenes/one"
        # asked again, Overwrite replaces it with tab 2's work
        _save(b2, p2, "shared")
        wait_until(lambda: s2.dialog is not None, what="overwrite dialog again")
        b2.click(s2.dialog[2])
        wait_until(lambda: "saved" in s2.info.content, what="tab 2 overwrote")
        assert json.loads(path.read_text())["scene_path"] == "scenes/two"
        # tab 1's next save over the name is asked now: the file is no longer the one it wrote
        second = path.read_bytes()
        _save(b1, p1, "shared")
        wait_until(lambda: s1.dialog is not None, what="tab 1 asked")
        assert path.read_bytes() == second
        b1.click(s1.dialog[3])

        # delete asks; confirmed, the file goes to the trash; Undo delete brings it back
        s1.refresh()
        b1.set_value(s1.known, "shared")
        wait_until(lambda: s1.known.value == "shared")
        b1.click(s1.delete_button)
        wait_until(lambda: s1.dialog is not None and s1.dialog[0] == "delete", what="delete dialog")
        assert path.exists()
        b1.click(s1.dialog[2])
        wait_until(lambda: not path.exists(), what="deleted")
        assert "shared" not in studio.sessions.names() and not s1.undelete_button.disabled
        (name, trashed), = studio.sessions.trashed()
        assert name == "shared" and trashed.read_bytes() == second
        b1.click(s1.undelete_button)
        wait_until(lambda: path.exists(), what="undeleted")
        assert path.read_bytes() == second and s1.known.value == "shared"
        # rename refuses an existing name with one message
        _save(b2, p2, "other")
        wait_until(lambda: (studio.config.sessions_dir / "other.json").exists())
        n = len(ctx1.errors)
        s1.rename("shared", "other")
        assert len(ctx1.errors) == n + 1 and "exists already" in ctx1.errors[-1]
    finally:
        b1.close()
        b2.close()


def test_a_new_tab_offers_a_dead_tabs_draft_with_whose_and_how_old(studio):
    store = studio.sessions
    store.save_draft(StudioSession(scene_path="scenes/one", task="PullDrawer"), "gone-1")
    os.utime(store.draft_path("gone-1"), (time.time() - 50 * 60,) * 2)
    b = FakeBrowser(studio.server.get_port())
    try:
        ctx, p = _tab(studio, set())
        sp = p["session"]
        assert sp.draft is not None and sp.draft.tab_id == "gone-1"
        assert "tab gone-1 (closed) · 50 min ago · scene one · PullDrawer" in sp.draft_info.content
    finally:
        b.close()
