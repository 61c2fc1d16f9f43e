"""Where the evaluation commands write: ``eval --json / --markdown / --rrd-dir``, ``eval-suite --out``
(``suite.json``, ``suite.md``) and ``spatial-map --out / --json``. An output is never inside an input (the
checkpoint, the memory, the demos), never two options on one file, never a folder, FIFO or a path under a
file, and it replaces only an earlier report of the same command, never a user's file. A refused output is
one line and exit 2 before any episode runs, and nothing on disk changes."""

from __future__ import annotations

import json
import os

import pytest

from afford_studio.cli import main
from tests.fuzz_util import refused, snapshot
from tests.test_fuzz_checkpoint import make_run


@pytest.fixture()
def no_episodes(monkeypatch):
    """``run_episodes`` replaced by a recorder: an output check must refuse before it is called."""
    import afford_studio.eval.runner as runner

    ran: list = []
    monkeypatch.setattr(runner, "run_episodes", lambda *a, **k: ran.append(1) or [])
    return ran


def _eval(tmp_path, *extra):
    return ["eval", "--task", "PullDrawer", "--controller", "oracle", "--affordance", "gt", "--render", "off",
            "--backend", "serial", "--no-progress", "--episodes", "1", *extra]


def _user_files(tmp_path):
    (tmp_path / "notes.txt").write_text("my notes")
    (tmp_path / "config.json").write_text(json.dumps({"mine": 1}))
    (tmp_path / "table.md").write_text("| my | table |\n")
    (tmp_path / "photo.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 64)
    (tmp_path / "rec.rrd").write_bytes(b"not a recording")
    (tmp_path / "adir").mkdir()
    os.mkfifo(tmp_path / "fifo.json")
    (tmp_path / "afile").write_text("x")


EVAL_CASES = [
    ("json-user-file", ["--json", "{t}/notes.txt"], "notes.txt exists and is not an eval report"),
    ("json-user-json", ["--json", "{t}/config.json"], "config.json exists and is not an eval report"),
    ("markdown-user-file", ["--json", "{t}/e.json", "--markdown", "{t}/table.md"],
     "table.md exists and is not an eval Markdown table"),
    ("json-is-markdown", ["--json", "{t}/same", "--markdown", "{t}/same"], "--markdown: {t}/same is also the --json output"),
    ("json-link-to-markdown", ["--json", "{t}/e.json", "--markdown", "{t}/lnk"], "is also the --json output"),
    ("rrd-file-many-episodes", ["--json", "{t}/e.json", "--rrd-dir", "{t}/one.rrd", "--episodes", "3"],
     "names one recording file but 3 episodes would each replace it"),
    ("rrd-user-file", ["--json", "{t}/e.json", "--rrd-dir", "{t}/rec.rrd"], "rec.rrd exists and is not a rerun recording"),
    ("rrd-dir-is-a-file", ["--json", "{t}/e.json", "--rrd-dir", "{t}/afile"], "{t}/afile is not a folder"),
    ("rrd-dir-under-a-file", ["--json", "{t}/e.json", "--rrd-dir", "{t}/afile/sub"], "{t}/afile is not a folder"),
    ("rrd-is-json", ["--json", "{t}/e.rrd", "--rrd-dir", "{t}/e.rrd"], "is also the --json output"),
    ("json-fifo", ["--json", "{t}/fifo.json"], "fifo.json is a FIFO"),
    ("json-folder", ["--json", "{t}/adir"], "adir is a folder"),
]


@pytest.mark.parametrize("case, extra, message", EVAL_CASES, ids=[c[0] for c in EVAL_CASES])
def test_eval_outputs_are_refused_before_the_first_episode(tmp_path, capsys, no_episodes, case, extra, message):
    _user_files(tmp_path)
    os.symlink(tmp_path / "e.json", tmp_path / "lnk")
    t = str(tmp_path)
    refused(_eval(tmp_path, *[a.format(t=t) for a in extra]), capsys, message.format(t=t), tmp_path)
    assert no_episodes == []


def test_eval_replaces_its_own_earlier_reports(tmp_path, capsys, no_episodes, monkeypatch):
    """An earlier report of eval (JSON and Markdown) is replaced as before; the recorder returns no
    episodes, so this is an empty run (exit 0 with a zero rate is what a fake runner gives)."""
    import afford_studio.eval.runner as runner
    from afford_studio.eval.episode import EpisodeResult, EpisodeSpec

    spec = EpisodeSpec(task="PullDrawer", category="drawer_cabinet", instance=0, split="seen_instance", level="easy", seed=1)
    monkeypatch.setattr(runner, "run_episodes", lambda *a, **k: [EpisodeResult(spec=spec, policy="oracle", success=True)])
    args = _eval(tmp_path, "--json", tmp_path / "e.json", "--markdown", tmp_path / "e.md")
    main([str(a) for a in args])
    first = (tmp_path / "e.json").read_text()
    assert first.lstrip().startswith('{\n "cell"') and (tmp_path / "e.md").read_text().startswith("| Task | Variant |")
    main([str(a) for a in args])  # the second run replaces both
    assert json.loads((tmp_path / "e.json").read_text())["cell"]["task"] == "PullDrawer"


def test_eval_output_inside_the_checkpoint_through_a_link_is_refused(tmp_path, capsys, no_episodes):
    run, _cfg, _sd = make_run(tmp_path / "run")
    os.symlink(run, tmp_path / "alias")
    refused(["eval", "--task", "PullDrawer", "--checkpoint", run, "--affordance", "gt", "--episodes", "1",
             "--backend", "serial", "--render", "off", "--no-progress", "--json", tmp_path / "e.json",
             "--markdown", tmp_path / "alias" / "notes.md"], capsys, "lies inside --checkpoint", tmp_path)
    assert no_episodes == []


# ---------------------------------------------------------------------- eval-suite
@pytest.fixture()
def suite_root(tmp_path, no_episodes):
    from afford_studio.affordance.memory import AffordanceMemory
    from afford_studio.policy.config import tiny_config
    from tests.test_memory import FakeEncoder, add

    root = tmp_path / "runs"
    for v in ("afforddp", "dp3"):
        make_run(root / "unified" / "OpenDoor" / v, tiny_config(v))
    mem = AffordanceMemory(root / "unified" / "OpenDoor" / "memory")
    add(mem, 0, encoder=FakeEncoder())
    return root


def _suite(root, out, *extra):
    return ["eval-suite", "--checkpoints", root, "--out", out, "--tables", "unified", "--tasks", "OpenDoor",
            "--episodes", "1", "--render", "off", "--backend", "serial", "--no-progress", *extra]


SUITE_CASES = [
    ("suite-json-user-file", lambda o: (o / "suite.json").write_text('{"mine": 1}'), ["--no-resume"],
     "suite.json exists and is not an eval-suite report"),
    ("suite-md-user-file", lambda o: (o / "suite.md").write_text("# my notes\n"), [],
     "suite.md exists and is not an eval-suite Markdown report"),
    ("suite-json-folder", lambda o: (o / "suite.json").mkdir(), ["--no-resume"], "suite.json is a folder"),
    ("suite-md-folder", lambda o: (o / "suite.md").mkdir(), [], "suite.md is a folder"),
    ("suite-md-fifo", lambda o: os.mkfifo(o / "suite.md"), [], "suite.md is a FIFO"),
]


@pytest.mark.parametrize("case, setup, extra, message", SUITE_CASES, ids=[c[0] for c in SUITE_CASES])
def test_suite_report_files_are_checked_first(suite_root, tmp_path, capsys, no_episodes, case, setup, extra, message):
    out = tmp_path / "out"
    out.mkdir()
    setup(out)
    refused(_suite(suite_root, out, "--affordance", "gt", *extra), capsys, message, tmp_path)
    assert no_episodes == []


@pytest.mark.parametrize("where", ["checkpoint", "memory", "checkpoint-by-link"])
def test_suite_out_inside_an_input_is_refused(suite_root, tmp_path, capsys, no_episodes, where):
    if where == "checkpoint":
        out = suite_root / "unified" / "OpenDoor" / "dp3" / "reports"
    elif where == "memory":
        out = suite_root / "unified" / "OpenDoor" / "memory" / "reports"
    else:
        os.symlink(suite_root / "unified" / "OpenDoor" / "afforddp", tmp_path / "alias")
        out = tmp_path / "alias" / "reports"
    refused(_suite(suite_root, out, "--affordance", "transfer"), capsys, "lies inside", tmp_path)
    assert no_episodes == [] and not out.exists()


def test_suite_rewrites_its_own_reports(suite_root, tmp_path, capsys, no_episodes):
    out = tmp_path / "out"
    main([str(a) for a in _suite(suite_root, out, "--affordance", "gt")])
    assert (out / "suite.json").is_file() and (out / "suite.md").is_file()
    main([str(a) for a in _suite(suite_root, out, "--affordance", "gt", "--no-resume")])  # replaced, not refused
    assert json.loads((out / "suite.json").read_text())["cells"]


# ---------------------------------------------------------------------- spatial-map
def _spatial(*extra):
    return ["spatial-map", "--task", "PullDrawer", "--controller", "oracle", "--affordance", "gt", "--render", "off",
            "--backend", "serial", "--no-progress", "--positions", "2", "--demo-seeds", "0", *extra]


SPATIAL_CASES = [
    ("out-user-png", ["--out", "{t}/photo.png"], "photo.png exists and is not a spatial-map PNG"),
    ("json-user-file", ["--out", "{t}/m.png", "--json", "{t}/config.json"], "config.json exists and is not a spatial-map report"),
    ("out-is-json", ["--out", "{t}/m.json"], "--json: {t}/m.json is also the --out output"),
    ("out-folder", ["--out", "{t}/adir"], "adir is a folder"),
    ("out-under-a-file", ["--out", "{t}/afile/m.png"], "{t}/afile is not a folder"),
    ("json-fifo", ["--out", "{t}/m.png", "--json", "{t}/fifo.json"], "fifo.json is a FIFO"),
    ("positions-0", ["--out", "{t}/m.png", "--positions", "0"], "--positions: must be an integer in [1,"),
    ("positions-negative", ["--out", "{t}/m.png", "--positions", "-5"], "--positions: must be an integer in [1,"),
    ("workers-0", ["--out", "{t}/m.png", "--workers", "0"], "--workers: must be an integer"),
    ("half-extent-nan", ["--out", "{t}/m.png", "--half-extent", "nan", "0.2"], "--half-extent: must be two finite"),
    ("half-extent-zero", ["--out", "{t}/m.png", "--half-extent", "0", "0.2"], "--half-extent: must be two finite"),
    ("center-inf", ["--out", "{t}/m.png", "--center", "inf", "0"], "--center: must be two finite"),
    ("center-far", ["--out", "{t}/m.png", "--center", "80", "0"], "--center: must be two finite"),
    ("demo-positions-garbage", ["--out", "{t}/m.png", "--demo-positions", "{t}/notes.txt"], "notes.txt: not valid JSON"),
    ("demo-positions-fifo", ["--out", "{t}/m.png", "--demo-positions", "{t}/fifo.json"], "fifo.json: is a FIFO"),
    ("demo-positions-nan", ["--out", "{t}/m.png", "--demo-positions", "{t}/nan.json"], "is not finite"),
    ("demo-positions-shape", ["--out", "{t}/m.png", "--demo-positions", "{t}/config.json"], "holds no list of [x, y]"),
    ("out-is-demo-positions", ["--out", "{t}/m.png", "--json", "{t}/pos.json", "--demo-positions", "{t}/pos.json"],
     "lies inside --demo-positions"),
]


@pytest.mark.parametrize("case, extra, message", SPATIAL_CASES, ids=[c[0] for c in SPATIAL_CASES])
def test_spatial_map_inputs_and_outputs_are_refused_first(tmp_path, capsys, no_episodes, case, extra, message):
    _user_files(tmp_path)
    (tmp_path / "nan.json").write_text('[[NaN, 0.1]]')
    (tmp_path / "pos.json").write_text('[[0.5, 0.1]]')
    t = str(tmp_path)
    refused(_spatial(*[a.format(t=t) for a in extra]), capsys, message.format(t=t), tmp_path)
    assert no_episodes == []


def test_spatial_map_writes_a_tagged_png_and_replaces_only_its_own(tmp_path, capsys, monkeypatch):
    import afford_studio.eval.runner as runner
    from afford_studio.eval.checks import SPATIAL_PNG_HEAD
    from afford_studio.eval.episode import EpisodeResult

    monkeypatch.setattr(runner, "run_episodes", lambda specs, *a, **k: [EpisodeResult(spec=s, policy="oracle", success=i % 2 == 0)
                                                                        for i, s in enumerate(specs)])
    (tmp_path / "pos.json").write_text('[[0.5, 0.1], [0.52, 0.12]]')
    args = [str(a) for a in _spatial("--out", tmp_path / "m.png", "--demo-positions", tmp_path / "pos.json")]
    main(args)
    png = (tmp_path / "m.png").read_bytes()
    assert SPATIAL_PNG_HEAD(png[:65536])
    rep = json.loads((tmp_path / "m.json").read_text())
    assert rep["successes"] == 1 and rep["n"] == 2 and rep["demo_positions"] == [[0.5, 0.1], [0.52, 0.12]]
    main(args)  # its own PNG and JSON are replaced
    assert snapshot(tmp_path)["m.png"]
