"""The studio in headless Debian chromium (Playwright), the whole flow a researcher walks: load the page
(default scene), set the task, retrieve (keyboard shortcut r), correct the contact by a click on the camera
image and by dragging the gizmo, undo (Ctrl+Z), run a rollout and watch the robot move and the door open, scrub it and draw
samples there with guidance active, save (Ctrl+S), reload the page and restore the draft; then Esc closes
Help, a double-clicked Run, the session loaded twice and the scene reloaded keep the object drawn (its meshes
change the rendered pixels), and saving over the session asks first. Screenshots of each step go to
$AFFORD_STUDIO_SCREENSHOTS (default: the test's temp folder)."""

from __future__ import annotations

import os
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

    st = Studio(StudioConfig(port=0, workspace=workspace, sessions_dir=tmp_path / "sessions", autosave_s=1.0),
                default_scene=workspace / "scenes" / "demo")
    shots = Path(os.environ.get("AFFORD_STUDIO_SCREENSHOTS", tmp_path / "shots"))
    shots.mkdir(parents=True, exist_ok=True)
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS)  # playwright makes a fresh profile
            page = browser.new_page(viewport={"width": 1500, "height": 900})
            page.add_init_script(NO_RENDERER_INFO)  # no software-WebGL note (see NO_RENDERER_INFO)
            page.goto(f"http://127.0.0.1:{st.server.get_port()}")
            cid = wait_until(lambda: sorted(st.tabs), timeout=60, what="browser tab")[0]
            ctx = st.wait_for_tab(cid)
            panels = st.panels[cid]
            wait_until(lambda: ctx.state.scene is not None, timeout=60, what="default scene")
            page.wait_for_function("Array.from(document.querySelectorAll('canvas')).some(c => c.width > 100)", timeout=60000)
            page.wait_for_timeout(3000)
            _dismiss(page, "Software WebGL")  # headless chromium renders in software; the note would cover the view
            _shot(page, shots / "1-scene.png")

            # set the task on the Scene tab (the demo's meta.json says OpenDoor; pick PullDrawer, then OpenDoor)
            for task in ("PullDrawer", "OpenDoor"):  # viser's dropdown: a Mantine combobox labelled "Task"
                page.get_by_role("combobox", name="Task", exact=True).click()
                page.get_by_role("option", name=task, exact=True).click()
                wait_until(lambda: ctx.state.session.task == task, timeout=20, what=f"task {task} from the dropdown")
            assert panels["rollout"].max_steps.value == "300"  # the task's own limit follows the task

            # retrieve with the keyboard shortcut
            focus = lambda: page.get_by_role("heading", name="afford-studio").first.click()  # noqa: E731 (page, not a field)
            focus()
            page.keyboard.press("r")
            wait_until(lambda: ctx.state.transfer is not None, timeout=180, what="transfer from the 'r' shortcut")
            first = ctx.state.transfer
            page.wait_for_timeout(1500)

            # correct by a click on the camera image: a pixel of the target part 15 px from the contact
            view = ctx.view
            pm = np.argwhere(np.asarray(first.part_mask))  # (M, 2) rows (v, u)
            d = np.abs(np.linalg.norm(pm - first.c2d[::-1], axis=1) - 15)
            v, u = pm[np.argmin(d)]
            _click_world(page, ctx, view.pixel_point(u, v))
            wait_until(lambda: ctx.state.transfer is not first, timeout=60, what="contact corrected by the image click")
            assert panels["contact"].last_click[0] == "image"
            assert np.abs(np.asarray(ctx.state.transfer.c2d) - [u, v]).max() <= 3
            page.wait_for_timeout(1500)
            _shot(page, shots / "2-image-click.png")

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
            rp.controller.value = "scripted expert (oracle)"
            rp.max_steps.value = "170"  # the expert opens this door from about step 125
            q0 = list(ctx.state.robot_q)
            page.get_by_role("button", name="Run rollout").click()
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
            rv = ctx.state.rollout_view
            assert rv["rrd"] and rv["rrd"] in rp.viewer_link.content
            page.wait_for_timeout(1000)
            _shot(page, shots / "3b-rollout-done.png")

            # scrub to the state nearest the contact and draw samples there: guidance acts
            tcp = np.asarray(rv["tcp"])
            k = int(np.argmin(np.linalg.norm(tcp - ctx.state.transfer.c3d, axis=1)))
            rp.replay.value = k
            wait_until(lambda: ctx.state.replay_k == k, what="replay scrubbed")
            k = max(o[0] for o in rp.observations() if o[0] <= k)  # the policy observes at chunk starts
            page.get_by_role("button", name="Samples here").click()
            wait_until(lambda: (ctx.state.samples_view or {}).get("state") == f"rollout step {k}" or ctx.errors,
                       timeout=180, what="samples at the rollout state")
            assert not [e for e in ctx.errors if "failed" in e], ctx.errors
            sv = ctx.state.samples_view
            assert sum(sv["per_step"]["guided"]) > 0 and sum(sv["per_step"]["unguided"]) == 0
            assert not sv["identical"]
            page.get_by_role("tab", name="Samples").click()
            page.wait_for_timeout(2000)
            _shot(page, shots / "4-samples-at-rollout-state.png")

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
    wait_until(lambda: ctx.state.rollout is not None, timeout=300, what="rollout after a double click")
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


def _project(p, cam, w, h):
    """Pixel of world point p in the browser's camera (viser: OpenCV convention, vertical fov)."""
    from scipy.spatial.transform import Rotation

    wxyz = np.asarray(cam.wxyz)
    R = Rotation.from_quat([wxyz[1], wxyz[2], wxyz[3], wxyz[0]]).as_matrix()
    pc = R.T @ (np.asarray(p) - np.asarray(cam.position))
    f = (h / 2) / np.tan(cam.fov / 2)
    return np.array([w / 2 + f * pc[0] / pc[2], h / 2 + f * pc[1] / pc[2]])
