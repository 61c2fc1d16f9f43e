"""The Demos tab's predictions view, driven over the websocket: a checkpoint of the workspace runs on a
stored episode at every chunk start (the same call as ``dataset view --policy``, so the same chunks), the
view draws the recorded / unguided / guided TCP paths of the frame's chunk, rings where guidance acted and
every chunk as a worm; the Chunk slider and the frame slider follow each other. A store whose data/, meta/
or scenes/ is a symlink out of the workspace is refused and the tab keeps what it showed."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest

from tests.test_dataset_view import _tiny_policy
from tests.test_studio_demos import _store
from tests.viser_client import FakeBrowser, settle, studio_tab_for, wait_until


@pytest.fixture()
def predictions_tab(tmp_path):
    ws = tmp_path / "ws"
    store = ws / "demos" / "pull.zarr"
    _store(store, [12, 10])
    ckpt = _tiny_policy(store, ws / "checkpoints" / "PullDrawer", "afforddp", 64)
    with studio_tab_for(ws, tmp_path / "sessions", autosave_s=3600) as (st, b, ctx, panels):
        yield st, b, ctx, panels, ws, ckpt


@pytest.mark.slow  # trains a tiny policy (two steps) first
def test_predictions_view_draws_the_cli_chunks(predictions_tab, tmp_path):
    st, b, ctx, panels, ws, ckpt = predictions_tab
    dp = panels["demos"]
    assert dp.checkpoint.value == "checkpoints/PullDrawer"  # found under the workspace
    assert dp.predict_button.disabled  # nothing opened yet
    b.click(dp.open_button)
    wait_until(lambda: dp.ep is not None and not dp.predict_button.disabled, what="episode 0 shown")
    b.click(dp.predict_button)
    wait_until(lambda: dp.preds is not None or [e for e in ctx.errors if "Predict" in e], timeout=120,
               what="predictions")
    assert not ctx.errors, ctx.errors
    preds = dp.preds
    # the library call the CLI makes, on the same episode: the very same chunks
    from afford_studio.pipelines import predict_episode
    from afford_studio.policy.checkpoint import load_policy

    ref = predict_episode(load_policy(ckpt, device="cpu"), ws / "demos" / "pull.zarr", 0)
    assert [c.start for c in preds.chunks] == [0, 4, 8] == [c.start for c in ref.chunks]
    assert preds.kinds == ("unguided", "guided")
    for c, r in zip(preds.chunks, ref.chunks):
        for k in preds.kinds:
            np.testing.assert_array_equal(c.predicted[k], r.predicted[k])
            assert c.error[k] == r.error[k]
            np.testing.assert_allclose(c.error[k], np.linalg.norm(c.predicted[k] - c.recorded, axis=1).mean())
        np.testing.assert_array_equal(c.active_rows, r.active_rows)
    # drawn: the frame's chunk as three paths and every chunk as the worm (3 chunks x 3 segments)
    settle(b)
    for kind in ("recorded", "unguided", "guided", "worm"):
        assert b.scene.shown(f"/demos/pred/{kind}"), (kind, sorted(b.scene.under("/demos")))
    assert b.scene.nodes["/demos/pred/worm"]["n_points"] == 2 * 3 * 3
    assert b.scene.nodes["/demos/pred/guided"]["n_points"] == 2 * 3
    assert "chunk **1/3** (steps 0-3)" in dp.pred_info.content and "guided" in dp.pred_info.content
    acted = [c for c in preds.chunks if np.any(c.active_rows)]
    print("chunks guidance acted on:", [c.start for c in acted])
    # the plots: the recorded dimension and each chunk's prediction at the steps it targets
    x, rec, ung, gui, mark = dp.pred_plot.data
    np.testing.assert_allclose(rec, dp.ep["action"][:, 0])
    np.testing.assert_allclose(gui[4:8], preds.chunks[1].predicted["guided"][:, 0])
    assert np.isfinite(ung).all() and np.isfinite(mark).sum() == 1
    np.testing.assert_allclose(dp.err_plot.data[2], [c.error["guided"] for c in preds.chunks])
    lo, hi = dp.pred_plot.scales["y"]["range"]  # set from the data: NaN (steps without a value) never blanks it
    finite = np.concatenate([rec, ung, gui])
    assert lo < finite.min() and hi > finite.max() and np.isfinite([lo, hi]).all()
    assert dp.err_plot.scales["y"]["range"][0] == 0.0 and dp.err_plot.scales["y"]["range"][1] > max(
        c.error[k] for c in preds.chunks for k in preds.kinds)
    # x spans the episode's steps and the chunks' starts, not the placeholder's 0-1 (the browser keeps a range)
    assert dp.pred_plot.scales["x"]["range"] == [0.0, float(len(rec) - 1)]
    assert dp.err_plot.scales["x"]["range"] == [float(preds.chunks[0].start), float(preds.chunks[-1].start)]
    # the Chunk slider moves the frame to the chunk's start; a frame inside a chunk moves the Chunk slider
    b.set_value(dp.chunk, 2)
    wait_until(lambda: int(dp.frame.value) == 8 and "chunk **3/3**" in dp.pred_info.content, what="chunk 3")
    b.set_value(dp.frame, 5)
    wait_until(lambda: int(dp.chunk.value) == 1 and "chunk **2/3** (steps 4-7)" in dp.pred_info.content,
               what="chunk 2 from frame 5")
    assert int(dp.frame.value) == 5  # the frame stays where the user put it
    settle(b)
    for c in acted:  # rings where guidance acted on the chunk shown
        b.set_value(dp.frame, c.start)
        wait_until(lambda c=c: f"chunk **{preds.chunks.index(c) + 1}/3**" in dp.pred_info.content, what="acted chunk")
        settle(b)
        assert b.scene.shown("/demos/pred/rings") and "guidance acted on" in dp.pred_info.content
        break
    # the worm off; then another episode clears the predictions
    b.set_value(dp.show_worm, False)
    wait_until(lambda: not dp.show_worm.value)
    settle(b)
    assert not b.scene.shown("/demos/pred/worm") and b.scene.shown("/demos/pred/guided")
    b.set_value(dp.episode, 1)
    wait_until(lambda: "episode **1**" in dp.details.content, what="episode 1")
    settle(b)
    assert dp.preds is None and set(b.scene.under("/demos/pred")) <= {"/demos/pred"} and dp.pred_info.content == ""


def test_store_with_links_out_of_the_workspace_is_refused(tmp_path):
    """data/, meta/ or scenes/ linked outside the workspace (or one array in data/): refused with a
    notification naming the link; the tab keeps the store it showed."""
    from web_panels.app import Studio
    from web_panels.context import StudioConfig

    ws = tmp_path / "ws"
    good = ws / "demos" / "good.zarr"
    _store(good, [5, 3])
    outside = tmp_path / "elsewhere"
    _store(outside / "real.zarr", [4])
    st = Studio(StudioConfig(port=0, workspace=ws, sessions_dir=tmp_path / "sessions", autosave_s=3600))
    b = FakeBrowser(st.server.get_port())
    try:
        cid = wait_until(lambda: sorted(st.tabs), what="tab")[0]
        ctx = st.wait_for_tab(cid)
        dp = st.panels[cid]["demos"]
        b.set_value(dp.path, "demos/good.zarr")
        wait_until(lambda: dp.path.value == "demos/good.zarr")
        b.click(dp.open_button)
        wait_until(lambda: dp.ep is not None and ctx.jobs["Open dataset"].done(), what="good store shown")
        summary = dp.summary.content
        for sub in ("data", "meta", "scenes", "data/state"):
            bad = ws / "demos" / f"bad_{sub.replace('/', '_')}.zarr"
            shutil.copytree(good, bad)
            shutil.rmtree(bad / sub)
            os.symlink(outside / "real.zarr" / sub, bad / sub)
            rel = str(bad.relative_to(ws))
            b.set_value(dp.path, rel)
            wait_until(lambda rel=rel: dp.path.value == rel)
            n = len(ctx.errors)
            b.click(dp.open_button)
            wait_until(lambda n=n: len(ctx.errors) > n and ctx.jobs["Open dataset"].done(), what=f"{sub} link refused")
            msg = ctx.errors[-1]
            assert msg.startswith("Open dataset failed: ") and f"{bad / sub} is a link to" in msg, msg
            assert "outside the allowed folders" in msg
            assert dp.store == good.resolve() and dp.summary.content == summary and len(dp.infos) == 2
    finally:
        b.close()
        st.stop()
