"""The studio in headless Debian chromium (Playwright): load the page, click through the main flow, click
the 3D canvas to set the contact, save screenshots, and check the canvas is not blank."""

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


@pytest.mark.browser
@pytest.mark.slow  # ~85 s: a headless chromium drives the studio
def test_browser_main_flow(workspace, tmp_path):
    if not os.path.exists(CHROMIUM):
        pytest.skip("Debian chromium is not installed (make setup installs it)")
    from playwright.sync_api import sync_playwright

    from web_panels.app import Studio
    from web_panels.context import StudioConfig

    st = Studio(StudioConfig(port=0, workspace=workspace, sessions_dir=tmp_path / "sessions"), default_scene=workspace / "scenes" / "demo")
    shots = Path(os.environ.get("AFFORD_STUDIO_SCREENSHOTS", tmp_path / "shots"))
    shots.mkdir(parents=True, exist_ok=True)
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS)  # playwright makes a fresh profile
            page = browser.new_page(viewport={"width": 1400, "height": 850})
            page.goto(f"http://127.0.0.1:{st.server.get_port()}")
            cid = wait_until(lambda: sorted(st.tabs), timeout=60, what="browser tab")[0]
            ctx = st.wait_for_tab(cid)
            wait_until(lambda: ctx.state.scene is not None, timeout=60, what="default scene")
            page.wait_for_function("Array.from(document.querySelectorAll('canvas')).some(c => c.width > 100)", timeout=60000)
            page.wait_for_timeout(3000)
            page.screenshot(path=str(shots / "1-scene.png"))
            page.get_by_role("tab", name="Memory").click()
            page.get_by_role("button", name="Retrieve + transfer").click()
            wait_until(lambda: ctx.state.transfer is not None, timeout=180, what="transfer after the button click")
            page.get_by_role("tab", name="Transfer").click()
            page.wait_for_timeout(1500)
            page.screenshot(path=str(shots / "2-transfer.png"))
            first = ctx.state.transfer
            # click the 3D canvas where the contact point is drawn: project it with the browser camera
            boxes = [c.bounding_box() for c in page.locator("canvas").all()]
            box = max((b for b in boxes if b), key=lambda b: b["width"] * b["height"])  # the 3D view
            cam = ctx.client.camera
            scene = ctx.state.scene
            obj = scene.point_cloud(scene.mask > 0)
            d = np.linalg.norm(obj - first.c3d, axis=1)  # away from the contact's drag gizmo
            aim = obj[np.argmin(np.abs(d - 0.18) + 10 * (obj[:, 2] < first.c3d[2]))]
            uv = _project(aim, cam, box["width"], box["height"])
            page.mouse.click(box["x"] + uv[0], box["y"] + uv[1])
            wait_until(lambda: st.panels[cid]["contact"].last_click is not None,
                       timeout=30, what="scene click reaching the server")
            wait_until(lambda: ctx.state.transfer is not first, timeout=60, what="contact corrected by the click")
            page.wait_for_timeout(1500)
            page.screenshot(path=str(shots / "3-corrected.png"))
            browser.close()
    finally:
        st.stop()
    img = np.asarray(Image.open(shots / "3-corrected.png").convert("RGB"), dtype=np.float32)
    view = img[:, : int(img.shape[1] * 0.6)]  # the 3D view (the GUI panel sits on the right)
    assert view.std() > 12, "the 3D canvas looks blank"
    assert ctx.state.transfer.overridden


def _project(p, cam, w, h):
    """Pixel of world point p in the browser's camera (viser: OpenCV convention, vertical fov)."""
    from scipy.spatial.transform import Rotation

    wxyz = np.asarray(cam.wxyz)
    R = Rotation.from_quat([wxyz[1], wxyz[2], wxyz[3], wxyz[0]]).as_matrix()
    pc = R.T @ (np.asarray(p) - np.asarray(cam.position))
    f = (h / 2) / np.tan(cam.fov / 2)
    return np.array([w / 2 + f * pc[0] / pc[2], h / 2 + f * pc[1] / pc[2]])
