"""Studio sessions and paths under bad input: malformed session files are one SessionError naming the file;
a crafted session name cannot make a rollout write outside the workspace; a symlinked color.png (or any
file of a scene folder) pointing outside the roots is refused and the previous scene stays; typed paths
with '..' or links cannot escape."""

from __future__ import annotations

import json
import os
from dataclasses import asdict
from pathlib import Path
from types import SimpleNamespace

import pytest

from afford_studio.errors import AffordStudioError
from afford_studio.perception.rgbd import save_scene
from tests.fuzz_util import snapshot
from tests.test_memory import small_scene
from web_panels.paths import PathNotAllowed, check_files_inside, confined_child, resolve_inside, safe_stem
from web_panels.sessions import SessionError, StudioSession, load_session

GOOD = asdict(StudioSession(name="s1", scene_path="scenes/demo"))

SESSION_CASES = [
    ("escaping-name", {**GOOD, "name": "../../../../outside/escaped"}, "not a valid session name"),
    ("slash-name", {**GOOD, "name": "a/b"}, "not a valid session name"),
    ("number-name", {**GOOD, "name": 7}, "not a valid session name"),
    ("unknown-field", {**GOOD, "evil": 1}, "unknown fields"),
    ("newer", {**GOOD, "version": 99}, "newer"),
    ("version-string", {**GOOD, "version": "1"}, "version must be an integer"),
    ("contact-2", {**GOOD, "contact_override": [1, 2]}, "3 numbers"),
    ("contact-int", {**GOOD, "contact_override": 5}, "3 numbers"),
    ("contact-far", {**GOOD, "contact_override": [1e300, 0, 0]}, "3 numbers"),
    ("contact-strings", {**GOOD, "contact_override": ["a", "b", "c"]}, "3 numbers"),
    ("list", [], "must hold a JSON object"),
    ("not-json", "{oops", "not valid JSON"),
    ("deep", "[" * 100_000 + "]" * 100_000, "nested deeper"),
    ("not-utf8", b"\xff\xfe", "not UTF-8"),
]


@pytest.mark.parametrize("case, content, message", SESSION_CASES, ids=[c[0] for c in SESSION_CASES])
def test_bad_session_file_is_one_typed_error(tmp_path, case, content, message):
    p = tmp_path / "s1.json"
    if isinstance(content, bytes):
        p.write_bytes(content)
    else:
        p.write_text(content if isinstance(content, str) else json.dumps(content))
    before = snapshot(tmp_path)
    with pytest.raises(SessionError) as err:
        load_session(p)
    assert isinstance(err.value, AffordStudioError)
    assert "s1.json" in str(err.value) and message in str(err.value), str(err.value)
    assert snapshot(tmp_path) == before


def test_a_good_session_loads(tmp_path):
    p = tmp_path / "s1.json"
    p.write_text(json.dumps(GOOD))
    assert load_session(p).name == "s1"


# ---------------------------------------------------------------------- a crafted name cannot escape
def _ctx(workspace: Path, name: str):
    return SimpleNamespace(config=SimpleNamespace(runs_dir=workspace / "runs", roots=[workspace]),
                           state=SimpleNamespace(session=SimpleNamespace(name=name)))


@pytest.mark.parametrize("name", ["../../../../outside/escaped", "/etc/passwd", "..", "", "a\x00b", "x" * 5000,
                                  "ok-name"])
def test_rollout_recording_stays_in_runs_whatever_the_session_name(tmp_path, name):
    from web_panels.rollout_panel import recording_path

    ws = tmp_path / "ws"
    ws.mkdir()
    p = recording_path(_ctx(ws, name))
    assert p.parent == (ws / "runs").resolve() and p.suffix == ".rrd"
    assert "/" not in p.name and not p.name.startswith(".")


def test_runs_folder_link_is_followed_but_names_cannot_leave_it(tmp_path):
    from web_panels.rollout_panel import recording_path

    ws = tmp_path / "ws"
    ws.mkdir()
    (tmp_path / "elsewhere").mkdir()
    os.symlink(tmp_path / "elsewhere", ws / "runs")  # the user's choice of folder for recordings
    assert recording_path(_ctx(ws, "../../x")).parent == (tmp_path / "elsewhere").resolve()
    with pytest.raises(PathNotAllowed):
        confined_child(ws / "runs", "../escape.rrd")


def test_confined_child_refuses_separators_and_links(tmp_path):
    (tmp_path / "runs").mkdir()
    (tmp_path / "outside").mkdir()
    for bad in ("../x", "a/b", "..", ".", "", "a\x00"):
        with pytest.raises(PathNotAllowed):
            confined_child(tmp_path / "runs", bad)
    os.symlink(tmp_path / "outside" / "f", tmp_path / "runs" / "link.rrd")
    with pytest.raises(PathNotAllowed, match="outside"):
        confined_child(tmp_path / "runs", "link.rrd")
    assert safe_stem("../../../../outside/escaped") == "outside_escaped"


# ---------------------------------------------------------------------- a symlink cannot escape
@pytest.fixture()
def roots(tmp_path):
    ws = tmp_path / "ws"
    save_scene(small_scene(0), ws / "scenes" / "good")
    outside = save_scene(small_scene(1), tmp_path / "outside" / "secret")
    return ws, outside


@pytest.mark.parametrize("name", ["color.png", "depth.png", "camera.json", "mask.png", "meta.json"])
def test_scene_file_linked_outside_the_roots_is_refused(roots, name):
    ws, outside = roots
    evil = ws / "scenes" / "evil"
    save_scene(small_scene(2), evil)
    (evil / name).unlink(missing_ok=True)
    os.symlink(outside / ("color.png" if name == "meta.json" else name), evil / name)
    with pytest.raises(PathNotAllowed, match=name):
        check_files_inside(resolve_inside("scenes/evil", [ws]), [ws])
    check_files_inside(resolve_inside("scenes/good", [ws]), [ws])  # an honest folder passes


def test_scene_panel_refuses_the_link_and_keeps_the_previous_scene(roots):
    from web_panels.scene_panel import ScenePanel

    ws, outside = roots
    evil = ws / "scenes" / "evil"
    save_scene(small_scene(2), evil)
    (evil / "color.png").unlink()
    os.symlink(outside / "color.png", evil / "color.png")
    errors, shown = [], []
    fake = SimpleNamespace(ctx=SimpleNamespace(config=SimpleNamespace(roots=[ws]), record=lambda *a, **k: None,
                                               error=lambda title, exc: errors.append((title, str(exc)))),
                           set_scene=lambda scene, folder: shown.append(folder))
    fake.read = lambda text: ScenePanel.read(fake, text)
    assert ScenePanel.load(fake, "scenes/evil") is None
    assert shown == [] and errors and "outside the allowed folders" in errors[0][1]
    for text in ("../outside/secret", str(outside), "scenes/../../outside/secret", "~/", "x" * 5000, "a\x00"):
        assert ScenePanel.load(fake, text) is None
    assert shown == []
    assert ScenePanel.load(fake, "scenes/good") is not None and shown == [(ws / "scenes" / "good").resolve()]


def test_linked_scene_folder_is_resolved_before_the_check(roots, tmp_path):
    ws, outside = roots
    os.symlink(outside, ws / "scenes" / "link")
    with pytest.raises(PathNotAllowed):
        resolve_inside("scenes/link", [ws])


def test_serve_prints_the_urls_it_answers_at():
    import socket

    from web_panels.serve import studio_urls

    assert studio_urls("127.0.0.1", 8080) == ["http://127.0.0.1:8080"]
    urls = studio_urls("0.0.0.0", 8080)
    assert urls[0] == "http://127.0.0.1:8080" and socket.gethostname() in urls[1] and "all interfaces" in urls[1]
    assert studio_urls("::1", 9) == ["http://[::1]:9"]


def test_serve_warns_on_a_non_loopback_host(monkeypatch, capsys, tmp_path):
    import web_panels.app as app
    import web_panels.serve as serve

    seen = {}

    class FakeStudio:
        def __init__(self, cfg, default_scene=None):
            seen["cfg"] = cfg

    monkeypatch.setattr(app, "Studio", FakeStudio)
    monkeypatch.setattr(app, "serve_forever", lambda studio: None)
    serve.serve(host="0.0.0.0", port=1, workspace=tmp_path, prepare=False)
    assert "exposes the studio" in capsys.readouterr().err
    assert seen["cfg"].sessions_dir == tmp_path / "sessions"  # sessions belong to the workspace given
    serve.serve(host="127.0.0.1", port=1, workspace=tmp_path, prepare=False)
    assert capsys.readouterr().err == ""
