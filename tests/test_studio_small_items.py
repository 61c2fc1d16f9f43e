"""Small studio behaviours, each a way it used to go wrong: typed numbers refused with one message (not run
with the previous value, not a huge seed turned into 0), a stopped rollout is no green "done", the opening
plot's units, range and replay marker, the rollout's contact line, the transfer warnings, the Load button
using the Known scenes choice, and the Samples tab saying what it still needs."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from afford_studio.perception.rgbd import save_scene
from tests.test_studio_scene import _synthetic_scene
from tests.viser_client import studio_tab_for, wait_until
from web_panels.inputs import MAX_SEED, InputError, parse_int
from web_panels.rollout_panel import contact_line, opening_plot, rollout_outcome


def test_parse_int_refuses_text_fractions_and_huge_values_with_one_message():
    assert parse_int("170", "Max control steps", 10, 1000) == 170
    assert parse_int(" 40 ", "Max control steps", 10, 1000) == 40 and parse_int(12.0, "Seed", 0, 99) == 12
    with pytest.raises(InputError, match=r"^Max control steps: 'abc' is not a whole number \(use 10 to 1000\)$"):
        parse_int("abc", "Max control steps", 10, 1000)
    with pytest.raises(InputError, match=r"^Seed: 99999999999999999999 is outside 0 to 2147483647$"):
        parse_int("99999999999999999999", "Seed", 0, MAX_SEED)
    with pytest.raises(InputError, match="not a whole number"):
        parse_int(2.5, "Seed", 0, MAX_SEED)
    with pytest.raises(InputError, match="outside"):
        parse_int("5", "Max control steps", 10, 1000)


def test_a_stopped_or_failed_rollout_is_no_green_done():
    stopped = SimpleNamespace(error="Traceback...\nstopped by the caller", success=False, steps=12, max_opening=0.0)
    assert rollout_outcome(stopped) == ("Rollout stopped", "stopped by the caller", "yellow")
    crashed = SimpleNamespace(error="RuntimeError: boom", success=False, steps=3, max_opening=0.0)
    assert rollout_outcome(crashed)[0::2] == ("Rollout failed", "red")
    failed = SimpleNamespace(error=None, success=False, steps=300, max_opening=0.1)
    assert rollout_outcome(failed)[0::2] == ("Rollout done: failure", "yellow")
    ok = SimpleNamespace(error=None, success=True, steps=150, max_opening=0.6)
    assert rollout_outcome(ok)[2] == "green"


def test_opening_plot_units_least_range_marker_and_a_run_stopped_at_once():
    rv = {"opening": [0.0, 1e-4, 0.5236], "steps": [1, 2, 3]}  # radians: 30 degrees at the end
    (x, y, mark), scales, axes = opening_plot(rv, "OpenDoor", 2)
    np.testing.assert_allclose(y, [0.0, np.degrees(1e-4), 30.0], atol=1e-3)
    assert axes[1]["label"] == "opening (°)" and scales["y"]["range"][1] == pytest.approx(33.0, abs=0.01)
    assert np.isnan(mark[[0, 2]]).all() and mark[1] == pytest.approx(np.degrees(1e-4))
    (x, y, _), scales, axes = opening_plot({"opening": [0.0, 2e-5]}, "OpenDoor", None)
    assert scales["y"]["range"] == [0.0, 10.0]  # 1e-4 rad of noise does not fill the height
    (x, y, _), scales, axes = opening_plot({"opening": [0.01, 0.02]}, "PullDrawer", None)
    assert axes[1]["label"] == "opening (cm)" and y.tolist() == pytest.approx([1.0, 2.0]) and scales["y"]["range"][1] == 5.0
    (x, y, _), scales, _ = opening_plot({"opening": [], "steps": []}, "OpenDoor", None)  # stopped before a step
    assert x.tolist() == [0.0, 1.0] and scales["x"]["range"] == [0.0, 1.0]
    (x, y, _), _, _ = opening_plot({"opening": [0.0, 0.1, 0.2], "steps": 2}, "OpenDoor", 1)  # a finished view
    assert x.tolist() == [0.0, 1.0, 2.0]


def test_contact_line_and_transfer_warnings():
    assert "transferred by the rollout itself" in contact_line({"contact": [0.5, 0.1, 0.4], "affordance_source": "transfer",
                                                               "contact_error": 0.021})
    assert "2.1 cm from the ground truth" in contact_line({"contact": [0.5, 0.1, 0.4], "affordance_source": "transfer",
                                                          "contact_error": 0.021})
    assert contact_line({}) == ""
    rng = np.random.default_rng(0)
    part = rng.random((50, 3)) * 0.05 + [0.6, 0.0, 0.5]
    from afford_studio.affordance.pipeline import TransferResult

    def warnings_of(**kw):  # TransferResult's checks on a stand-in holding only the fields they read
        ns = SimpleNamespace(**kw)
        ns.aligned_source_points = lambda points=None: TransferResult.aligned_source_points(ns, points)
        return TransferResult.warnings(ns)

    good = dict(fitness=0.9, part_points=part, source_part_points=part - part.mean(0),
                source=SimpleNamespace(contact=np.zeros(3)), R=np.eye(3), c3d=part.mean(0), info={})
    assert warnings_of(**good) == []
    w = warnings_of(**dict(good, fitness=0.66, c3d=part.mean(0) + [0, 0, 0.2]))
    assert len(w) == 2 and "fitness 0.66 is low" in w[0] and "20 cm from the target part" in w[1]


@pytest.fixture()
def tab(tmp_path):
    from web_panels.context import StudioConfig

    cfg = StudioConfig(port=0, workspace=tmp_path / "ws", sessions_dir=tmp_path / "sessions", autosave_s=3600)
    save_scene(_synthetic_scene(), cfg.scenes_dir / "mine")
    with studio_tab_for(cfg.workspace, cfg.sessions_dir, autosave_s=3600) as tab:
        yield tab


def test_in_the_tab_known_scene_loads_and_bad_numbers_are_refused(tab):
    st, b, ctx, panels = tab
    sp = panels["scene"]
    assert sp.known.value == "scenes/mine" and sp.path.value == ""
    assert panels["samples"].info.content.startswith("*needs a scene (Scene tab)")
    b.click(sp.load_button)  # the Folder field is empty: the Known scenes choice loads
    wait_until(lambda: ctx.state.scene is not None or ctx.errors, what="scene loaded from Known scenes")
    assert not ctx.errors, ctx.errors
    wait_until(lambda: "a policy checkpoint for PullDrawer" in panels["samples"].info.content, what="samples needs")
    assert panels["samples"].info.content.startswith("*needs a transfer (Memory tab: Retrieve), a policy checkpoint")
    # "abc" in max steps: refused with one message, no rollout started
    rp = panels["rollout"]
    b.set_value(rp.max_steps, "abc")
    wait_until(lambda: rp.max_steps.value == "abc")
    n = len(ctx.errors)
    b.click(rp.run_button)
    wait_until(lambda: len(ctx.errors) > n, what="refusal")
    assert ctx.errors[-1] == "Cannot start a rollout: Max control steps: 'abc' is not a whole number (use 10 to 1000)"
    assert "Rollout" not in ctx.jobs
    # a huge seed is refused, not turned into 0
    for panel, button, title in ((sp, sp.capture_button, "Cannot capture"),
                                 (panels["samples"], panels["samples"].draw_button, "Cannot draw samples")):
        b.set_value(panel.seed, "12345678901234567890")
        wait_until(lambda: panel.seed.value == "12345678901234567890")
        n = len(ctx.errors)
        b.click(button)
        wait_until(lambda: len(ctx.errors) > n, what=f"{title} refusal")
        assert ctx.errors[-1] == f"{title}: Seed: 12345678901234567890 is outside 0 to {MAX_SEED}"
    assert "Capture" not in ctx.jobs and "Sampling" not in ctx.jobs
