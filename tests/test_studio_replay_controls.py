"""The Rollout tab's replay controls over the websocket, on a finished rollout restored into the tab: Play
walks the replay to the end (robot and readout follow) and stops there, Pause stops it where it is, a new
Play at the end starts from step 0; Download sends the rollout's .rrd byte for byte; a recording outside
the workspace or not a recording is refused. The running-jobs line above the tabs shows a job's progress."""

from __future__ import annotations

import numpy as np
import pytest

from tests.viser_client import settle, studio_tab_for, wait_until
from web_panels.rollout_panel import play_steps


def _view(rrd, n=60):
    """A finished OpenDoor rollout's view as a session holds it (robot joints and opening per step)."""
    q = np.zeros((n + 1, 9))
    q[:, 0] = np.linspace(0.0, 0.6, n + 1)
    q[:, 3], q[:, 5] = -2.0, 2.0
    opening = np.linspace(0.0, 0.6, n + 1)
    return {"task": "OpenDoor", "success": True, "steps": n, "ever_grasped": True, "guidance_chunks": 0,
            "n_chunks": 0, "opening": opening.tolist(), "joints": q.tolist(),
            "tcp": np.stack([np.linspace(0.3, 0.5, n + 1), np.zeros(n + 1), np.full(n + 1, 0.4)], 1).tolist(),
            "chunks": [], "rrd": str(rrd), "max_opening": 0.6}


@pytest.fixture()
def rollout_tab(tmp_path):
    ws = tmp_path / "ws"
    (ws / "runs").mkdir(parents=True)
    with studio_tab_for(ws, tmp_path / "sessions", autosave_s=3600) as (st, b, ctx, panels):
        yield st, b, ctx, panels, ws


def _restore(ctx, rp, view):
    with ctx.lock:
        ctx.state.rollout_view = view
        ctx.state.replay_k = len(view["joints"]) - 1
    rp.show(view)


def test_play_pause_and_speed(rollout_tab):
    st, b, ctx, panels, ws = rollout_tab
    rp = panels["rollout"]
    assert rp.play_button.disabled and rp.download_button.disabled  # no rollout yet
    view = _view(ws / "runs" / "r.rrd")
    _restore(ctx, rp, view)
    assert not rp.play_button.disabled and int(rp.replay.value) == 60
    assert "replay step **60** / 60" in rp.readout.content and "opening **34.4 °**" in rp.readout.content
    # Play at the end starts from 0 and runs to the end, then stops by itself
    b.set_value(rp.speed, "4x")
    wait_until(lambda: rp.speed.value == "4x")
    b.click(rp.play_button)
    wait_until(lambda: rp.playing, what="playing")
    assert rp.play_button.label == "Pause"
    wait_until(lambda: not rp.playing, timeout=30, what="replay at its end")
    assert int(rp.replay.value) == 60 and ctx.state.replay_k == 60 and rp.play_button.label == "Play"
    np.testing.assert_allclose(ctx.state.robot_q, view["joints"][60])
    # Pause stops it where it is, and it stays there
    b.set_value(rp.speed, "0.25x")
    wait_until(lambda: rp.speed.value == "0.25x")
    b.click(rp.play_button)
    wait_until(lambda: 2 <= int(rp.replay.value) < 60, timeout=30, what="replay under way")
    b.click(rp.play_button)
    wait_until(lambda: not rp.playing and rp.play_button.label == "Play", what="paused")
    k = int(rp.replay.value)
    settle(b)
    assert int(rp.replay.value) == k < 60 and ctx.state.replay_k == k
    assert f"replay step **{k}** / 60" in rp.readout.content
    np.testing.assert_allclose(ctx.state.robot_q, view["joints"][k])
    assert play_steps("1x", 25.0) == 25.0 / 8.0 and play_steps("4x", 25.0) == 12.5


def test_download_the_recording(rollout_tab, tmp_path):
    st, b, ctx, panels, ws = rollout_tab
    rp = panels["rollout"]
    rrd = ws / "runs" / "r.rrd"
    payload = b"RRF2" + np.random.default_rng(0).bytes(3 * 1024 * 1024 + 17)  # several 1 MiB parts
    rrd.write_bytes(payload)
    _restore(ctx, rp, _view(rrd))
    assert not rp.download_button.disabled
    b.click(rp.download_button)
    got = wait_until(lambda: b.downloaded("r.rrd"), timeout=60, what="the downloaded recording")
    assert got == payload and rp.downloads == ["r.rrd"]
    # not a recording, and a recording outside the workspace: refused with one message, nothing sent
    bad = ws / "runs" / "bad.rrd"
    bad.write_bytes(b"not rerun")
    outside = tmp_path / "elsewhere.rrd"
    outside.write_bytes(payload)
    for path, want in ((bad, "is not a rerun recording"), (outside, "is outside the allowed folders")):
        _restore(ctx, rp, _view(path))
        n = len(ctx.errors)
        b.click(rp.download_button)
        wait_until(lambda n=n: len(ctx.errors) > n, what="refusal")
        assert ctx.errors[-1].startswith("Cannot download the recording: ") and want in ctx.errors[-1], ctx.errors[-1]
    assert rp.downloads == ["r.rrd"]


def test_running_jobs_line(rollout_tab):
    """A job's progress shows in the line above the tabs while it runs, and the line empties after."""
    import threading

    st, b, ctx, panels, ws = rollout_tab
    go = threading.Event()
    seen = []

    def job(report):
        report(0.4, "chunk 2/5")
        seen.append(ctx.jobs_md.content)
        go.wait(10)
        return 1

    fut = ctx.run_job("Predict chunks", job)
    wait_until(lambda: seen, what="job reported")
    assert seen[0] == "<small>running: **Predict chunks** 40% (chunk 2/5)</small>"
    go.set()
    fut.result(10)
    assert ctx.jobs_md.content == "" and ctx.running == {}
