"""The studio in headless Debian chromium (Playwright), the whole flow a researcher walks: load the page
(default scene), set the task, retrieve (keyboard shortcut r), correct the contact by a click on the camera
image and by dragging the gizmo, undo (Ctrl+Z), run a rollout and watch the robot move and the door open, scrub it and draw
samples there with guidance active, save (Ctrl+S), reload the page and restore the draft; then Esc closes
Help, a double-clicked Run, the session loaded twice and the scene reloaded keep the object drawn (its meshes
change the rendered pixels), and saving over the session asks first; the replay plays and pauses, the plot's
legend reads values under the mouse, the rollout's .rrd downloads; the Demos tab draws a checkpoint's predicted
chunks against a demonstration's recorded actions. Screenshots of each step go to $AFFORD_STUDIO_SCREENSHOTS
(default: the test's temp folder); with $AFFORD_STUDIO_README_IMAGES set, the README's images are written
there under their names. The walk counts the user's inputs from page load to a corrected transfer, a
successful rollout and guided samples, and the server time of those jobs (``walk.json`` beside the shots)."""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from tests.viser_client import wait_until

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]



# viser warns of software WebGL when WEBGL_debug_renderer_info names a software renderer (SwiftShader here); with
# the extension hidden it skips that check, so the note never covers the screenshots (runs before viser's code)
NO_RENDERER_INFO = """(() => { for (const C of [self.WebGLRenderingContext, self.WebGL2RenderingContext]) {
  if (!C) continue;
  const get = C.prototype.getExtension;
  C.prototype.getExtension = function (name) { return name === 'WEBGL_debug_renderer_info' ? null : get.call(this, name); };
} })();"""


def _dismiss(page, text: str) -> None:
    """Close viser's notification that contains ``text``, if it is there (its close button is the nearest
    button of the text's ancestors)."""
    for _ in range(3):
        close = page.locator(f"xpath=//body//*[not(self::script) and contains(text(), '{text}')]/ancestor::div[.//button][1]//button")
        if not close.count():
            return
        try:
            close.first.click(timeout=2000)
        except Exception:
            pass
        page.wait_for_timeout(300)


def _shot(page, path) -> None:
    """A screenshot without the software-WebGL note of headless chromium over the view."""
    _dismiss(page, "Software WebGL")
    page.screenshot(path=str(path))


def _readme_shot(page, readme, name) -> None:
    """A README image (``docs/images/<name>``) when $AFFORD_STUDIO_README_IMAGES names a folder."""
    if readme is not None:
        _shot(page, readme / name)


def _demo_store(root: Path):
    """One scripted-expert OpenDoor demonstration recorded as the shipped OpenDoor policy observes (512 points,
    640x480), and that checkpoint, under ``root`` (an extra root of the studio)."""
    from afford_studio.data.collect import collect_demos
    from afford_studio.workspace import SHIPPED_CHECKPOINTS

    ckpt = root / "checkpoints" / "OpenDoor"
    shutil.copytree(SHIPPED_CHECKPOINTS / "OpenDoor", ckpt)
    out = root / "demos" / "opendoor.zarr"
    collect_demos("OpenDoor", "train", 1, "easy", str(out), n_points=512, obs_width=640, obs_height=480,
                  progress=False)
    return out, ckpt


def _choose(page, label: str, option: str) -> None:
    """Pick ``option`` of viser's dropdown ``label`` (a Mantine combobox): two clicks."""
    page.get_by_role("combobox", name=label, exact=True).click()
    page.get_by_role("option", name=option, exact=True).click()


def _canvas_box(page):
    boxes = [c.bounding_box() for c in page.locator("canvas").all()]
    return max((b for b in boxes if b), key=lambda b: b["width"] * b["height"])  # the 3D view


def _click_world(page, ctx, p):
    box = _canvas_box(page)
    uv = _project(p, ctx.client.camera, box["width"], box["height"])
    page.mouse.click(box["x"] + uv[0], box["y"] + uv[1])


@pytest.mark.browser
@pytest.mark.slow  # minutes: a headless chromium drives the whole studio flow
def test_browser_full_flow(workspace, tiny_policy, tmp_path):
    if not os.path.exists(CHROMIUM):
        pytest.skip("Debian chromium is not installed (make setup installs it)")
    from playwright.sync_api import sync_playwright

    from web_panels.app import Studio
    from web_panels.context import StudioConfig

    extra = tmp_path / "extra"  # the demonstration store and the shipped checkpoint for the Demos tab
    store, shipped = _demo_store(extra)
    st = Studio(StudioConfig(port=0, workspace=workspace, sessions_dir=tmp_path / "sessions", autosave_s=1.0,
                             extra_roots=(extra,)),
                default_scene=workspace / "scenes" / "demo")
    shots = Path(os.environ.get("AFFORD_STUDIO_SCREENSHOTS", tmp_path / "shots"))
    shots.mkdir(parents=True, exist_ok=True)
    readme = Path(os.environ["AFFORD_STUDIO_README_IMAGES"]) if os.environ.get("AFFORD_STUDIO_README_IMAGES") else None
    if readme is not None:
        readme.mkdir(parents=True, exist_ok=True)
    inputs: list[str] = []  # the user's inputs from page load to transfer, rollout and samples
    server_s: dict[str, float] = {}  # the server time of the jobs they started
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS)  # playwright makes a fresh profile
            page = browser.new_page(viewport={"width": 1500, "height": 900})
            page.add_init_script(NO_RENDERER_INFO)  # no software-WebGL note (see NO_RENDERER_INFO)
            page.set_default_timeout(90000)  # software WebGL on two shared, busy cores: clicks can wait long
            page.goto(f"http://127.0.0.1:{st.server.get_port()}")
            cid = wait_until(lambda: sorted(st.tabs), timeout=60, what="browser tab")[0]
            ctx = st.wait_for_tab(cid)
            panels = st.panels[cid]
            wait_until(lambda: ctx.state.scene is not None, timeout=60, what="default scene")
            page.wait_for_function("Array.from(document.querySelectorAll('canvas')).some(c => c.width > 100)", timeout=60000)
            page.wait_for_timeout(3000)
            _dismiss(page, "Software WebGL")  # headless chromium renders in software; the note would cover the view
            _shot(page, shots / "1-scene.png")

            # set the task on the Scene tab (the demo's meta.json says OpenDoor; pick PullDrawer, then OpenDoor):
            # a check of the dropdown, not an input the walk needs
            for task in ("PullDrawer", "OpenDoor"):  # viser's dropdown: a Mantine combobox labelled "Task"
                page.get_by_role("combobox", name="Task", exact=True).click()
                page.get_by_role("option", name=task, exact=True).click()
                wait_until(lambda: ctx.state.session.task == task, timeout=20, what=f"task {task} from the dropdown")
            assert panels["rollout"].max_steps.value == "300"  # the task's own limit follows the task

            # retrieve with the keyboard shortcut
            focus = lambda: page.get_by_role("heading", name="afford-studio").first.click()  # noqa: E731 (page, not a field)
            focus()
            ctx.timings.pop("Transfer", None)
            page.keyboard.press("r")
            inputs.append("r (retrieve + transfer)")
            wait_until(lambda: ctx.state.transfer is not None, timeout=180, what="transfer from the 'r' shortcut")
            server_s["Transfer"] = wait_until(lambda: ctx.timings.get("Transfer"), what="transfer time")
            first = ctx.state.transfer
            page.wait_for_timeout(1500)

            # correct by a click on the camera image: a pixel of the target part 15 px from the contact
            view = ctx.view
            pm = np.argwhere(np.asarray(first.part_mask))  # (M, 2) rows (v, u)
            d = np.abs(np.linalg.norm(pm - first.c2d[::-1], axis=1) - 15)
            v, u = pm[np.argmin(d)]
            ctx.timings.pop("Correct contact", None)
            _click_world(page, ctx, view.pixel_point(u, v))
            inputs.append("click on the camera image (correct the contact)")
            wait_until(lambda: ctx.state.transfer is not first, timeout=60, what="contact corrected by the image click")
            server_s["Correct contact"] = wait_until(lambda: ctx.timings.get("Correct contact"), what="correction time")
            assert panels["contact"].last_click[0] == "image"
            assert np.abs(np.asarray(ctx.state.transfer.c2d) - [u, v]).max() <= 3
            page.wait_for_timeout(1500)
            _shot(page, shots / "2-image-click.png")
            page.get_by_role("tab", name="Transfer").click()  # to look at it (the screenshot), not needed
            page.wait_for_timeout(1000)
            _readme_shot(page, readme, "studio-transfer-corrected.png")

            # correct by dragging the gizmo's z arrow
            by_click = ctx.state.transfer
            c = np.asarray(by_click.c3d)
            box = _canvas_box(page)
            a = _project(c + [0, 0, 0.16 * 0.8], ctx.client.camera, box["width"], box["height"])
            page.mouse.move(box["x"] + a[0], box["y"] + a[1])
            page.mouse.down()
            for k in range(1, 11):
                page.mouse.move(box["x"] + a[0], box["y"] + a[1] - 3 * k)
                page.wait_for_timeout(30)
            page.mouse.up()
            wait_until(lambda: ctx.state.transfer is not by_click, timeout=60, what="contact corrected by the gizmo")
            assert ctx.state.session.corrections[-1]["how"] == "gizmo"
            assert len(ctx.state.history) == 3

            # undo the gizmo correction
            focus()
            page.keyboard.press("Control+z")
            wait_until(lambda: ctx.state.transfer is by_click, timeout=20, what="undo with Ctrl+Z")

            # a rollout with the scripted expert: the robot moves while it runs
            rp = panels["rollout"]
            assert rp.max_steps.value == "300"  # the task's own limit (DEFAULT_MAX_STEPS)
            page.get_by_role("tab", name="Rollout").click()
            inputs.append("Rollout tab")
            _choose(page, "Controller", "scripted expert (oracle)")  # the test's tiny policy cannot open doors
            inputs += ["Controller dropdown", "scripted expert option"]
            wait_until(lambda: rp.controller.value == "scripted expert (oracle)", what="controller chosen")
            steps_box = page.locator("xpath=//label[normalize-space()='Max control steps']/ancestor::div"
                                     "[contains(@class,'mantine-Flex-root')][1]//input").first
            steps_box.fill("170")  # the expert opens this door from about step 125
            steps_box.press("Tab")
            inputs.append("Max control steps typed (170)")
            wait_until(lambda: rp.max_steps.value == "170", what="max steps typed")
            q0 = list(ctx.state.robot_q)
            ctx.timings.pop("Rollout", None)
            page.get_by_role("button", name="Run rollout").click()
            inputs.append("Run rollout")
            wait_until(lambda: getattr(rp, "live_frames", 0) >= 3, timeout=300, what="live robot frames")
            assert ctx.state.robot_q != q0
            cfg0 = ctx.view.object_cfg.copy()  # the door's joint, drawn live
            # while it runs: the door visibly opening (or the rollout over, which the assertions below catch)
            wait_until(lambda: ctx.state.rollout is not None or (ctx.state.live and max(ctx.state.live["opening"]) > 0.08),
                       timeout=400, what="the door opening live")
            # the view draws live frames at a few fps, behind the state by a frame or more under load: wait for
            # the drawn door itself to open (live, or in the finished rollout's last frame)
            wait_until(lambda: ctx.view.object_cfg is not None and np.abs(ctx.view.object_cfg - cfg0).max() > 0.04,
                       timeout=120, what="the drawn door opening")
            page.wait_for_timeout(300)
            _shot(page, shots / "3-live-rollout.png")
            wait_until(lambda: ctx.state.rollout is not None, timeout=400, what="rollout result")
            server_s["Rollout"] = wait_until(lambda: ctx.timings.get("Rollout"), what="rollout time")
            rv = ctx.state.rollout_view
            assert rv["rrd"] and rv["rrd"] in rp.viewer_link.content
            assert rv["success"], rv.get("error")
            page.wait_for_timeout(1000)
            _shot(page, shots / "3b-rollout-done.png")
            _readme_shot(page, readme, "studio-rollout.png")
            _replay_controls(page, ctx, rp, rv, shots)

            # scrub to the state nearest the contact and draw samples there: guidance acts
            tcp = np.asarray(rv["tcp"])
            k = int(np.argmin(np.linalg.norm(tcp - ctx.state.transfer.c3d, axis=1)))
            rp.replay.value = k
            inputs.append("Replay step slider dragged")  # set by the test; a user drags the slider
            wait_until(lambda: ctx.state.replay_k == k, what="replay scrubbed")
            k = max(o[0] for o in rp.observations() if o[0] <= k)  # the policy observes at chunk starts
            ctx.timings.pop("Sampling", None)
            page.get_by_role("button", name="Samples here").click()
            inputs.append("Samples here")
            wait_until(lambda: (ctx.state.samples_view or {}).get("state") == f"rollout step {k}" or ctx.errors,
                       timeout=180, what="samples at the rollout state")
            assert not [e for e in ctx.errors if "failed" in e], ctx.errors
            sv = ctx.state.samples_view
            assert sum(sv["per_step"]["guided"]) > 0 and sum(sv["per_step"]["unguided"]) == 0
            assert not sv["identical"]
            server_s["Sampling"] = wait_until(lambda: ctx.timings.get("Sampling"), what="sampling time")
            page.get_by_role("tab", name="Samples").click()
            inputs.append("Samples tab (to read the debugger)")
            page.wait_for_timeout(2000)
            _shot(page, shots / "4-samples-at-rollout-state.png")
            _readme_shot(page, readme, "studio-guided-samples-rings.png")
            walk = {"inputs": inputs, "n_inputs": len(inputs), "server_s": server_s,
                    "server_s_total": round(sum(server_s.values()), 3)}
            (shots / "walk.json").write_text(json.dumps(walk, indent=1))
            print("walk:", json.dumps(walk))
            assert len(inputs) <= 10, inputs
            # save with Ctrl+S under a typed name
            page.get_by_role("tab", name="Session").click()
            name_box = page.locator("xpath=//label[normalize-space()='Session name']/ancestor::div"
                                    "[contains(@class,'mantine-Flex-root')][1]//input").first
            name_box.fill("browser-flow")
            name_box.press("Tab")
            wait_until(lambda: panels["session"].name.value == "browser-flow", what="session name typed")
            focus()
            page.keyboard.press("Control+s")
            saved = st.config.sessions_dir / "browser-flow.json"
            wait_until(saved.exists, timeout=30, what="session saved by Ctrl+S")
            want_c = ctx.state.transfer.c3d.copy()

            # reload the page: the new tab offers the draft and restores everything
            page.reload()
            cid2 = wait_until(lambda: sorted(set(st.tabs) - {cid}), timeout=60, what="tab after reload")[0]
            ctx2 = st.wait_for_tab(cid2)
            p2 = st.panels[cid2]
            wait_until(lambda: p2["session"].draft is not None, what="draft offered")
            page.wait_for_function("Array.from(document.querySelectorAll('canvas')).some(c => c.width > 100)", timeout=60000)
            page.wait_for_timeout(1000)
            _dismiss(page, "Software WebGL")
            page.get_by_role("tab", name="Session").click()
            page.get_by_role("button", name="Restore last draft").click()
            wait_until(lambda: ctx2.state.transfer is not None and ctx2.state.rollout_view is not None, timeout=180,
                       what="draft restored")
            assert np.allclose(ctx2.state.transfer.c3d, want_c, atol=1e-6)
            assert ctx2.state.samples_view["state"] == f"rollout step {k}"
            assert ctx2.state.replay_k == k  # robot and door where the samples were drawn
            assert ctx2.state.session.name == "browser-flow"
            page.wait_for_timeout(2500)
            _shot(page, shots / "5-restored.png")
            page.get_by_role("tab", name="Samples").click()  # the restored debugger: its plots, scrolled into view
            page.get_by_text("TCP-to-contact distance per horizon step").first.scroll_into_view_if_needed()
            page.wait_for_timeout(1500)
            _shot(page, shots / "6-restored-guidance-plots.png")
            _after_restore(page, st, ctx2, p2, shots)
            _demos_predictions(page, ctx2, p2, store, shipped, shots, readme)
            browser.close()
    finally:
        st.stop()
    img = np.asarray(Image.open(shots / "5-restored.png").convert("RGB"), dtype=np.float32)
    view = img[:, : int(img.shape[1] * 0.6)]  # the 3D view (the GUI panel sits on the right)
    assert view.std() > 12, "the 3D canvas looks blank"


def _view_pixels(page, path) -> np.ndarray:
    _shot(page, path)
    img = np.asarray(Image.open(path).convert("RGB"), dtype=np.float32)
    return img[:, : int(img.shape[1] * 0.6)]  # the 3D view (the GUI panel sits on the right)


def _assert_object_on_screen(page, ctx, path) -> None:
    """The browser renders the object's meshes: hiding only them (their build's root frame, no redraw)
    changes the 3D view's pixels, and showing them again brings the picture back."""
    assert ctx.view.object_model is not None and ctx.view._scene_drops_object
    page.wait_for_timeout(1500)
    shown = _view_pixels(page, path)
    root = ctx.view._object_root
    root.visible = False
    page.wait_for_timeout(1500)
    hidden = _view_pixels(page, path.with_name(path.stem + "-object-hidden.png"))
    root.visible = True
    page.wait_for_timeout(1500)
    again = _view_pixels(page, path)
    changed = np.abs(shown - hidden).max(-1) > 40  # pixels the object's meshes cover
    assert changed.mean() > 0.002, f"the object's meshes cover {changed.mean():.4%} of the view"
    assert (np.abs(again - shown).max(-1) > 40).mean() < 0.5 * changed.mean()


def _after_restore(page, st, ctx, panels, shots) -> None:
    """The sequences that used to lose the object or a session: Esc closes Help; a double-clicked Run; the
    session loaded twice; the scene reloaded; saving over an existing session asks (Cancel keeps the file,
    Overwrite replaces it)."""
    # Help opens with ?, Esc closes it
    page.get_by_role("heading", name="afford-studio").first.click()
    page.keyboard.press("?")
    page.get_by_text("Keyboard shortcuts").first.wait_for(state="visible", timeout=10000)
    page.keyboard.press("Escape")
    page.get_by_text("Keyboard shortcuts").first.wait_for(state="hidden", timeout=10000)

    # a double-clicked Run: one rollout, the object drawn at its end
    rp = panels["rollout"]
    page.get_by_role("tab", name="Rollout").click()
    rp.controller.value = "scripted expert (oracle)"
    rp.max_steps.value = "40"
    ctx.state.rollout = None
    n_err = len(ctx.errors)
    page.get_by_role("button", name="Run rollout").dblclick()
    # the second click is refused while the first runs; on a loaded machine it can reach the server after the
    # first rollout ended and start a second one: wait until no rollout runs and a result is shown
    page.wait_for_timeout(1000)
    wait_until(lambda: ctx.state.rollout is not None and ctx.jobs["Rollout"].done(), timeout=300,
               what="rollout after a double click")
    assert len(ctx.errors) == n_err, ctx.errors
    assert ctx.state.rollout_view.get("object")
    _assert_object_on_screen(page, ctx, shots / "7-double-run.png")

    # the session loaded twice into the tab showing its rollout
    sp = panels["session"]
    page.get_by_role("tab", name="Session").click()
    sp.known.value = "browser-flow"
    for i in range(2):
        sp.info.content = ""
        page.get_by_role("button", name="Load session").click()
        wait_until(lambda: "restored" in sp.info.content or ctx.errors[n_err:], timeout=180, what=f"session load {i + 1}")
        assert not ctx.errors[n_err:], ctx.errors
    wait_until(lambda: ctx.view.object_model is not None, timeout=30, what="object after the loads")
    _assert_object_on_screen(page, ctx, shots / "8-session-loaded-twice.png")

    # the scene reloaded: no rollout, no object model, the cloud whole again
    scp = panels["scene"]
    page.get_by_role("tab", name="Scene").click()
    scp.path.value = "scenes/demo"
    page.get_by_role("button", name="Load scene").click()
    wait_until(lambda: ctx.state.rollout_view is None and ctx.jobs["Load scene"].done(), timeout=60, what="scene reload")
    wait_until(lambda: ctx.view.object_model is None and not ctx.view._scene_drops_object, what="cloud whole")

    # saving over a named session this tab neither wrote nor loaded (another tab's): asked; Cancel keeps the
    # file, Overwrite replaces it (the tab loaded browser-flow itself, so saving over that one is not asked)
    from web_panels.sessions import StudioSession

    st.sessions.save(StudioSession(scene_path="scenes/demo", task="OpenDoor"), "another-tab")
    saved = st.config.sessions_dir / "another-tab.json"
    before = saved.read_bytes()
    sp.name.value = "another-tab"
    page.get_by_role("heading", name="afford-studio").first.click()
    page.keyboard.press("Control+s")
    page.get_by_role("button", name="Overwrite").wait_for(state="visible", timeout=20000)
    _shot(page, shots / "9-overwrite-asked.png")
    page.get_by_role("button", name="Cancel").click()
    page.wait_for_timeout(1000)
    assert saved.read_bytes() == before and sp.dialog is None
    page.get_by_role("heading", name="afford-studio").first.click()
    page.keyboard.press("Control+s")
    page.get_by_role("button", name="Overwrite").click()
    wait_until(lambda: saved.read_bytes() != before, timeout=30, what="overwritten after consent")


def _replay_controls(page, ctx, rp, rv, shots) -> None:
    """The finished rollout's replay plays and pauses in the browser, the opening plot's legend reads the value
    under the mouse, and the .rrd downloads byte for byte."""
    chart = page.locator(".uplot", has_text="opening over time").first
    chart.scroll_into_view_if_needed()
    box = chart.locator(".u-over").first.bounding_box()
    page.mouse.move(box["x"] + 0.6 * box["width"], box["y"] + 0.5 * box["height"])
    page.wait_for_timeout(500)
    legend = chart.locator(".u-legend").first.inner_text()
    assert re.search(r"opening[^\n]*\n?\s*-?\d+(\.\d+)?", legend), legend  # a number under the mouse, not "--"
    _shot(page, shots / "3c-plot-hover.png")
    rp.speed.value = "0.25x"  # about 6 steps a second: still playing when the Pause click arrives
    last = len(rv["joints"]) - 1
    for _ in range(3):  # on a loaded machine the Pause click can arrive after the replay ended (it then plays
        # again from step 0 and runs to the end): try again from the end
        wait_until(lambda: not rp.playing, timeout=120, what="replay at rest")
        rp.replay.value = last
        page.get_by_role("button", name="Play", exact=True).click()  # at the end: plays from step 0
        wait_until(lambda: rp.playing, what="replay playing")
        page.get_by_role("button", name="Pause", exact=True).click()
        wait_until(lambda: not rp.playing, timeout=120, what="replay paused")
        k = int(rp.replay.value)
        if k < last:
            break
    assert k < last and ctx.state.replay_k == k
    with page.expect_download(timeout=60000) as dl:
        page.get_by_role("button", name="Download recording (.rrd)").click()
    assert Path(dl.value.path()).read_bytes() == Path(rv["rrd"]).read_bytes()
    assert dl.value.suggested_filename == Path(rv["rrd"]).name


def _demos_predictions(page, ctx, panels, store, shipped, shots, readme) -> None:
    """The Demos tab: open the demonstration, run the shipped checkpoint on it (Predict chunks) and see its
    chunks against the recorded actions drawn in the browser (hiding them changes the view's pixels)."""
    dp = panels["demos"]
    page.get_by_role("tab", name="Demos").click()
    dp.path.value = str(store)
    page.get_by_role("button", name="Open dataset").click()
    wait_until(lambda: dp.ep is not None and ctx.jobs["Open dataset"].done(), timeout=60, what="demo opened")
    _choose(page, "Policy checkpoint", dp._rel(shipped))
    wait_until(lambda: dp.checkpoint.value == dp._rel(shipped), what="checkpoint chosen")
    titles = ("action: recorded vs predicted chunks", "per-chunk error to the recorded actions")
    empty = {t: _chart_pixels(page, t) for t in titles}  # the placeholder plots, before any prediction
    page.get_by_role("button", name="Predict chunks").click()
    wait_until(lambda: dp.preds is not None or [e for e in ctx.errors if "Predict" in e], timeout=300,
               what="predictions")
    assert dp.preds is not None, ctx.errors
    acted = [c for c in dp.preds.chunks if c.active_rows is not None and np.any(c.active_rows)]
    c = acted[0] if acted else dp.preds.chunks[len(dp.preds.chunks) // 2]
    dp.frame.value = int(c.start)
    wait_until(lambda: f"chunk **{dp.preds.chunks.index(c) + 1}/" in dp.pred_info.content, what="chunk shown")
    assert {"/demos/pred/recorded", "/demos/pred/unguided", "/demos/pred/guided", "/demos/pred/worm"} <= set(dp.pred_nodes)
    assert ("/demos/pred/rings" in dp.pred_nodes) == bool(np.any(c.active_rows))
    for _ in range(5):  # the plots re-render when their data and scales arrive: retry a detached element
        try:
            page.get_by_text("per-chunk error to the recorded actions").first.scroll_into_view_if_needed(timeout=10000)
            break
        except Exception:
            page.wait_for_timeout(1000)
    for t in titles:  # the screenshot waits for the plots to draw the predictions, not their placeholders
        _wait_chart_drawn(page, t, empty[t])
    shown = _view_pixels(page, shots / "10-demos-predictions.png")
    _readme_shot(page, readme, "studio-demos-predictions.png")
    for h in dp.pred_nodes.values():
        h.visible = False
    page.wait_for_timeout(1500)
    hidden = _view_pixels(page, shots / "10-demos-predictions-hidden.png")
    for h in dp.pred_nodes.values():
        h.visible = True
    changed = np.abs(shown - hidden).max(-1) > 40
    assert changed.mean() > 0.0005, f"the predicted chunks cover {changed.mean():.4%} of the view"


def _chart_pixels(page, title: str, tries: int = 5) -> bytes:
    """A PNG of the uPlot chart titled ``title`` (scrolled into view). The plots re-render when their data
    and scales arrive, so on a loaded machine a chart can be replaced or still moving when it is located:
    look again, up to ``tries`` times."""
    for i in range(tries):
        chart = page.locator(".uplot", has_text=title).first
        try:
            chart.scroll_into_view_if_needed(timeout=10000)
            return chart.screenshot()
        except Exception:
            if i == tries - 1:
                raise
            page.wait_for_timeout(1000)


def _wait_chart_drawn(page, title: str, empty: bytes, timeout: float = 60.0) -> None:
    """Until the chart differs from its placeholder ``empty`` and two looks a second apart agree (its data and
    scales have arrived and been drawn)."""
    import time

    last, t0 = None, time.time()
    while time.time() - t0 < timeout:
        try:
            now = _chart_pixels(page, title, tries=1)
        except Exception:  # re-rendered between locating and capturing: look again
            now = None
        if now is not None and now != empty and now == last:
            return
        last = now
        page.wait_for_timeout(1000)
    raise AssertionError(f"the plot {title!r} never settled on the predictions")


def _project(p, cam, w, h):
    """Pixel of world point p in the browser's camera (viser: OpenCV convention, vertical fov)."""
    from scipy.spatial.transform import Rotation

    wxyz = np.asarray(cam.wxyz)
    R = Rotation.from_quat([wxyz[1], wxyz[2], wxyz[3], wxyz[0]]).as_matrix()
    pc = R.T @ (np.asarray(p) - np.asarray(cam.position))
    f = (h / 2) / np.tan(cam.fov / 2)
    return np.array([w / 2 + f * pc[0] / pc[2], h / 2 + f * pc[1] / pc[2]])
