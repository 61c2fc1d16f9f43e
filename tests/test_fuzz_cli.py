"""Command-line arguments under bad input: every refused input is one line on stderr (no traceback) and exit
code 2, destructive commands validate before touching anything and nothing on disk changes; runs that
produced nothing exit non-zero; `replay FILE` works as the README shows."""

from __future__ import annotations

import json

import pytest

from afford_studio.affordance.memory import AffordanceMemory
from afford_studio.cli import main
from afford_studio.perception.rgbd import save_scene
from tests.fuzz_util import snapshot
from tests.test_memory import FakeEncoder, add, small_scene, traj


@pytest.fixture()
def ws(tmp_path):
    mem = AffordanceMemory(tmp_path / "M")
    for i in range(3):
        add(mem, i, encoder=FakeEncoder())
    (tmp_path / "victim").mkdir()
    (tmp_path / "victim" / "precious.txt").write_text("keep")
    (tmp_path / "DIR").mkdir()
    (tmp_path / "DIR" / "notes.txt").write_text("keep")
    sc = small_scene(5)
    sc.meta = {"contact": [0.5, 0.0, 0.4], "trajectory": traj([0.5, 0.0, 0.4]).tolist()}
    save_scene(sc, tmp_path / "scene")
    bad = save_scene(sc, tmp_path / "badscene")
    cam = json.loads((bad / "camera.json").read_text())
    cam["width"] = [640]
    (bad / "camera.json").write_text(json.dumps(cam))
    (bad / "intrinsic.json").unlink()
    (tmp_path / "notjson.json").write_text("[[0, 0")
    return tmp_path


def _cli(argv, capsys):
    with pytest.raises(SystemExit) as ex:
        main(argv)
    err = capsys.readouterr().err
    return ex.value.code, err


CASES = [
    ("build-missing-data", ["memory", "build", "--data", "{t}/missing.zarr", "--out", "{t}/DIR"], "dataset does not exist"),
    ("build-data-not-zarr", ["memory", "build", "--data", "{t}/victim", "--out", "{t}/new"], "not a readable replay store"),
    ("build-no-data", ["memory", "build", "--out", "{t}/DIR"], "needs --data"),
    ("remove-dotdot", ["memory", "remove", "--entry", "..", "--out", "{t}/M"], "entry id '..'"),
    ("remove-escape", ["memory", "remove", "--entry", "../../victim", "--out", "{t}/M"], "entry id"),
    ("remove-unknown", ["memory", "remove", "--entry", "nope", "--out", "{t}/M"], "no entry 'nope'"),
    ("remove-no-entry", ["memory", "remove", "--out", "{t}/M"], "needs --entry"),
    ("remove-not-memory", ["memory", "remove", "--entry", "x", "--out", "{t}/victim"], "not an afford-studio memory"),
    ("repair-not-memory", ["memory", "repair", "--out", "{t}/DIR"], "not an afford-studio memory"),
    ("list-not-memory", ["memory", "list", "--out", "{t}/victim"], "not an afford-studio memory"),
    ("list-missing", ["memory", "list", "--out", "{t}/nowhere"], "does not exist"),
    ("list-long-path", ["memory", "list", "--out", "x" * 10_000], "too long"),  # ENAMETOOLONG: "File name too long"
    ("add-escape-id", ["memory", "add", "--scene", "{t}/scene", "--task", "OpenDoor", "--out", "{t}/M", "--entry", "../../x"], "entry id"),
    ("add-bad-camera", ["memory", "add", "--scene", "{t}/badscene", "--task", "OpenDoor", "--out", "{t}/M"], "width must be an integer"),
    ("add-missing-scene", ["memory", "add", "--scene", "{t}/noscene", "--task", "OpenDoor", "--out", "{t}/M"], "does not exist"),
    ("add-no-task", ["memory", "add", "--scene", "{t}/scene", "--out", "{t}/M"], "needs --scene DIR and --task"),
    ("add-bad-trajectory", ["memory", "add", "--scene", "{t}/scene", "--task", "OpenDoor", "--out", "{t}/M",
                            "--trajectory", "{t}/notjson.json"], "not valid JSON"),
    ("add-far-contact", ["memory", "add", "--scene", "{t}/scene", "--task", "OpenDoor", "--out", "{t}/M",
                         "--contact", "1e300", "0", "0"], "outside the scene's bounds"),
    ("add-into-non-memory", ["memory", "add", "--scene", "{t}/scene", "--task", "OpenDoor", "--out", "{t}/DIR"], "not an afford-studio memory"),
    ("render-onto-folder", ["render", "--out", "{t}/DIR"], "not a scene folder"),
    ("render-onto-file", ["render", "--out", "{t}/notjson.json"], "not a folder"),
    ("replay-missing", ["replay", "{t}/none.rrd"], "no such file"),
    ("unknown-command", ["frobnicate"], "unknown command"),
]


@pytest.mark.parametrize("case, argv, message", CASES, ids=[c[0] for c in CASES])
def test_refused_input_is_one_line_exit_2_and_changes_nothing(ws, capsys, monkeypatch, case, argv, message):
    import afford_studio.perception.features as feats

    monkeypatch.setattr(feats, "make_global_encoder", lambda spec=None: FakeEncoder())
    argv = [a.replace("{t}", str(ws)) for a in argv]
    before = snapshot(ws)
    code, err = _cli(argv, capsys)
    assert code == 2, (code, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and message.lower() in lines[0].lower(), err
    assert "Traceback" not in err
    assert snapshot(ws) == before


def test_tyro_argument_errors_exit_2(ws, capsys):
    before = snapshot(ws)
    for argv in (["memory", "add", "--contact", "a", "b", "c", "--out", str(ws / "M")],
                 ["memory", "frob"], ["render", "--seed", "x"], ["memory", "list", "--per-object", "1.5"]):
        code, err = _cli(argv, capsys)
        assert code == 2, argv
    assert snapshot(ws) == before


def test_good_commands_still_work(ws, capsys, monkeypatch):
    import afford_studio.perception.features as feats

    monkeypatch.setattr(feats, "make_global_encoder", lambda spec=None: FakeEncoder())
    main(["memory", "add", "--scene", str(ws / "scene"), "--task", "OpenDoor", "--out", str(ws / "M"), "--entry", "new-1"])
    main(["memory", "remove", "--entry", "e001", "--out", str(ws / "M")])
    main(["memory", "repair", "--out", str(ws / "M")])
    out = capsys.readouterr().out
    assert "added new-1" in out and "removed e001 (3 entries left)" in out
    assert sorted(e.id for e in AffordanceMemory(ws / "M", create=False)) == ["e000", "e002", "new-1"]


def test_render_overwrite_flag_is_checked_before_rendering(tmp_path):
    from afford_studio.errors import UsageError
    from afford_studio.sim.commands import check_scene_output

    d = save_scene(small_scene(0), tmp_path / "s")
    check_scene_output(d)  # a scene folder may be replaced
    (d / "notes.txt").write_text("mine")
    with pytest.raises(UsageError):
        check_scene_output(d)
    check_scene_output(d, overwrite=True)
    check_scene_output(tmp_path / "new")


def test_collect_that_records_nothing_exits_1(monkeypatch, capsys):
    import afford_studio.data.collect as col

    monkeypatch.setattr(col, "collect_demos", lambda *a, **k: {"out": "x.zarr", "collection_episodes": 0, "stored": 0,
                                                              "new": 0, "failures": 12, "success_rate": 0.0,
                                                              "seconds": 1.0})
    with pytest.raises(SystemExit) as ex:
        main(["collect", "--task", "OpenDoor", "--episodes", "3"])
    assert ex.value.code == 1 and "no demonstration was recorded" in capsys.readouterr().err
    # a resumed collection that already has its demos is a success
    monkeypatch.setattr(col, "collect_demos", lambda *a, **k: {"out": "x.zarr", "collection_episodes": 3, "stored": 3,
                                                              "new": 0, "failures": 0, "success_rate": 0.0,
                                                              "seconds": 1.0})
    main(["collect", "--task", "OpenDoor", "--episodes", "3"])



@pytest.mark.parametrize("task,split,message", [("PullDrawer", "extra_train", "split extra_train has no PullDrawer objects"),
                                                ("CloseDrawer", "scaled_train", "split scaled_train has no CloseDrawer objects"),
                                                ("PullDrawer", "family_train", "split family_train has no PullDrawer objects"),
                                                ("PullDrawer", "nope", "unknown split 'nope'")])
def test_collect_refuses_a_split_in_one_line_before_writing(tmp_path, capsys, task, split, message):
    out = tmp_path / "demos.zarr"
    with pytest.raises(SystemExit) as ex:
        main(["collect", "--task", task, "--split", split, "--episodes", "1", "--out", str(out)])
    err = capsys.readouterr().err
    assert ex.value.code == 2 and message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not out.exists()

def test_replay_takes_the_file_positionally(capsys):
    with pytest.raises(SystemExit) as ex:
        main(["replay", "--help"])
    assert ex.value.code == 0
    assert "FILE.rrd" in capsys.readouterr().out


def test_eval_whose_every_episode_crashed_exits_1(tmp_path, monkeypatch, capsys):
    import afford_studio.eval.runner as runner
    from afford_studio.eval.episode import EpisodeResult

    calls = []

    def crashed(specs, src, opts, **kw):
        calls.append(len(specs))
        return [EpisodeResult(spec=s, policy="oracle", error="Traceback ...\nRuntimeError: boom") for s in specs]

    monkeypatch.setattr(runner, "run_episodes", crashed)
    out = tmp_path / "e.json"
    argv = ["eval", "--task", "OpenDoor", "--controller", "oracle", "--episodes", "2", "--affordance", "gt",
            "--render", "off", "--backend", "serial", "--json", str(out), "--no-progress"]
    with pytest.raises(SystemExit) as ex:
        main(argv)
    assert ex.value.code == 1 and calls == [2]
    assert "every one of the 2 episodes crashed" in capsys.readouterr().err
    assert len(json.loads(out.read_text())["episodes"]) == 2  # the report is still written
    # one good episode among crashed ones: a measurement, exit 0
    monkeypatch.setattr(runner, "run_episodes", lambda specs, src, opts, **kw: [
        EpisodeResult(spec=s, policy="oracle", success=i == 0, error=None if i == 0 else "boom") for i, s in enumerate(specs)])
    main(argv)
