"""Contact panel: set or correct the contact by a click on the camera image (drawn as a plane in the 3D view),
a click on the cloud (ray -> nearest point), the drag gizmo, or a typed pixel; undo / redo of corrections;
export of the corrected affordance (contact + trajectory) as JSON without going through the memory."""

from __future__ import annotations

import json
import time

import numpy as np

from afford_studio.io import atomic_write_json
from afford_studio.perception.pointcloud import ray_pick
from web_panels import resources
from web_panels.context import TabContext


class ContactPanel:
    def __init__(self, ctx: TabContext, panels: dict):
        self.ctx = ctx
        self.panels = panels
        gui = ctx.client.gui
        self.click_mode = gui.add_checkbox("Click the cloud sets the contact", True,
                                           hint="clicks on the camera image always set it")
        with gui.add_folder("Pixel", expand_by_default=False):
            self.u = gui.add_number("Pixel u", 320, min=0, step=1)
            self.v = gui.add_number("Pixel v", 240, min=0, step=1)
            self.pixel_button = gui.add_button("Set contact from pixel", icon="crosshair")
        self.undo_button = gui.add_button("Undo correction", icon="arrow-back-up", disabled=True)
        self.redo_button = gui.add_button("Redo correction", icon="arrow-forward-up", disabled=True)
        self.export_button = gui.add_button("Export affordance JSON", icon="download", disabled=True)
        self.info = gui.add_markdown("*no contact yet*")
        self.progress = gui.add_progress_bar(0.0, visible=False, animated=True)
        self.last_click = None  # (ray origin, direction) of the last click on the 3D view
        self.last_export = None
        self._log: list[dict] = []  # every correction of the current transfer chain (undone ones too, for redo)
        self._cloud = None  # (scene, its world points) for ray picking
        self._pending = None  # (kw, how) of a click that came while a correction was running
        self.pixel_button.on_click(lambda _: self.set_pixel(int(self.u.value), int(self.v.value)))
        self.undo_button.on_click(lambda _: self.undo())
        self.redo_button.on_click(lambda _: self.redo())
        self.export_button.on_click(lambda _: self.export())
        ctx.client.scene.on_click()(self._on_click)
        ctx.view.on_image_click = self._on_image_click
        ctx.view.on_gizmo = lambda p: self.set_contact(p, how="gizmo")
        ctx.view.on_candidate = lambda p: self.set_contact(p, how="candidate")
        ctx.on("transfer_changed", self._update_info)
        ctx.on("scene_changed", self._update_info)

    # ------------------------------------------------------------------ input
    def _on_click(self, event) -> None:
        if event.ray_origin is not None and self.ctx.view.image_pixel(event.ray_origin, event.ray_direction) is not None:
            return  # on the camera image: its own click handler sets the contact from the pixel
        self.last_click = (event.ray_origin, event.ray_direction)
        st = self.ctx.state
        if not self.click_mode.value or st.scene is None or event.ray_origin is None:
            return
        self.pick(event.ray_origin, event.ray_direction)

    def _on_image_click(self, u: int, v: int) -> None:
        self.last_click = ("image", (u, v))
        self.set_pixel(u, v, how="image click")

    def pick(self, origin, direction):
        """Ray from the browser camera -> nearest scene point -> corrected contact."""
        scene = self.ctx.state.scene
        if self._cloud is None or self._cloud[0] is not scene:
            self._cloud = (scene, scene.point_cloud())  # back-projected once per scene
        pts = self._cloud[1]
        i = ray_pick(pts, origin, direction)
        if i is None:
            self.ctx.notify("No point under the cursor", "click on the object's points", color="yellow")
            return None
        return self.set_contact(pts[i], how="cloud click")

    def set_pixel(self, u: int, v: int, how: str = "pixel"):
        st = self.ctx.state
        if st.scene is None:
            self.ctx.error("No scene", "load a scene first")
            return None
        if not (0 <= u < st.scene.width and 0 <= v < st.scene.height):
            self.ctx.error("Pixel outside the image", f"({u}, {v}) is outside {st.scene.width}x{st.scene.height}")
            return None
        if st.scene.depth[v, u] <= 0:
            self.ctx.error("No depth at that pixel", f"pixel ({u}, {v}) has no valid depth; click on the object")
            return None
        return self._override(dict(pixel=(u, v)), how)

    def set_contact(self, p, how: str = "contact"):
        return self._override(dict(contact=np.asarray(p, dtype=np.float64)), how)

    def _preview(self, kw: dict) -> bool:
        """Draw the click at once: the contact marker at the clicked point and the current trajectory moved
        onto it, labelled as a preview, until the recomputed transfer (parts, ICP, trajectory) replaces it."""
        st = self.ctx.state
        res = st.transfer
        if res is None or st.scene is None:
            return False
        if "pixel" in kw:
            u, v = (int(x) for x in kw["pixel"])
            c = st.scene.pixel_to_world(v, u)
            if c is None:
                return False
        else:
            c = np.asarray(kw["contact"], dtype=np.float64).reshape(3)
        tau = np.asarray(res.tau, dtype=np.float64)
        with self.ctx.lock:
            st.preview = {"c3d": np.asarray(c, float), "tau": tau - tau[0] + c}
        self.ctx.changed("contact", "trajectory")
        return True

    def _clear_preview(self) -> None:
        if self.ctx.state.preview is not None:
            with self.ctx.lock:
                self.ctx.state.preview = None
            self.ctx.changed("contact", "trajectory")

    def _override(self, kw: dict, how: str):
        st = self.ctx.state
        if st.session.task is None:
            self.ctx.error("No task", "choose the scene's task on the Scene tab first")
            return None
        t0 = time.perf_counter()
        if self._preview(kw):
            self.ctx.record("Contact preview", time.perf_counter() - t0)
        running = self.ctx.jobs.get("Correct contact")
        if running is not None and not running.done():
            self._pending = (kw, how)  # the latest click wins; it starts when the running correction ends
            return running
        return self._start(kw, how)

    def _next(self, fut) -> None:
        """A correction ended: start the click that came meanwhile, or drop a failed one's preview."""
        pending, self._pending = self._pending, None
        if pending is not None:
            self._start(*pending)
        elif fut.exception() is not None:
            self._clear_preview()

    def _start(self, kw: dict, how: str):
        st = self.ctx.state
        prev, task, scene = st.transfer, st.session.task, st.scene

        def job(report):
            pipe = resources.pipeline(self.ctx.resources)
            base = prev if prev is not None else pipe.transfer(scene, task)
            return base, pipe.override(base, **kw)

        def done(out):
            base, res = out
            with self.ctx.lock:
                if not st.history:
                    st.history, st.hist_i = [base], 0
                del st.history[st.hist_i + 1:]
                st.history.append(res)
                st.hist_i = len(st.history) - 1
                rec = {k: (list(map(float, v)) if k != "source" else v) for k, v in kw.items()}
                self._log = self._log[: st.hist_i - 1] + [dict(rec, how=how)]  # corrections, redo ones included
            self.apply(res)

        fut = self.ctx.run_job("Correct contact", job, on_done=done, progress=self.progress)
        if fut is not None:
            fut.add_done_callback(self._next)
        return fut

    # ------------------------------------------------------------------ history
    def apply(self, res) -> None:
        """Make ``res`` the tab's transfer (from history) and redraw what depends on it."""
        with self.ctx.lock:
            st = self.ctx.state
            if len(st.history) <= 1:
                self._log = []
            st.transfer = res
            if self._pending is None:
                st.preview = None
            st.session.corrections = list(self._log[: max(st.hist_i, 0)])  # the corrections applied now
            st.session.contact_override = res.c3d.tolist() if res.overridden else None
            st.session.source_entry = res.source.id
            st.session.last_transfer = res.summary()
            st.dirty = True
        self.ctx.changed("image", "source", "parts", "contact", "trajectory", "samples")
        self.ctx.emit("transfer_changed")

    def undo(self):
        st = self.ctx.state
        if st.hist_i <= 0:
            self.ctx.notify("Nothing to undo", color="yellow")
            return None
        t0 = time.perf_counter()
        st.hist_i -= 1
        self.apply(st.history[st.hist_i])
        self.ctx.record("Undo", time.perf_counter() - t0)
        return st.transfer

    def redo(self):
        st = self.ctx.state
        if st.hist_i >= len(st.history) - 1:
            self.ctx.notify("Nothing to redo", color="yellow")
            return None
        t0 = time.perf_counter()
        st.hist_i += 1
        self.apply(st.history[st.hist_i])
        self.ctx.record("Redo", time.perf_counter() - t0)
        return st.transfer

    def affordance_json(self) -> dict:
        st = self.ctx.state
        res = st.transfer
        return {"task": res.task, "scene": st.session.scene_path, "source_entry": res.source.id,
                "contact": res.c3d.tolist(), "contact_pixel": np.asarray(res.c2d).tolist(),
                "trajectory": np.asarray(res.tau).tolist(), "corrected": bool(res.overridden),
                "corrections": st.session.corrections, "fitness": float(res.fitness), "exported_at": time.time()}

    def export(self):
        """Write ``<workspace>/exports/<session>-<time>.affordance.json`` and offer it as a download."""
        st = self.ctx.state
        if st.transfer is None:
            self.ctx.error("Nothing to export", "run a transfer first")
            return None
        data = self.affordance_json()
        name = f"{st.session.name}-{time.strftime('%Y%m%d-%H%M%S')}.affordance.json"
        try:
            path = atomic_write_json(self.ctx.config.exports_dir / name, data)
        except OSError as exc:
            self.ctx.error("Could not export", exc)
            return None
        try:
            self.ctx.client.send_file_download(name, json.dumps(data, indent=1).encode())
        except Exception:
            pass
        self.last_export = path
        self.ctx.notify("Exported", f"{path.relative_to(self.ctx.config.workspace)}", color="green")
        return path

    def _update_info(self) -> None:
        st = self.ctx.state
        self.undo_button.disabled = st.hist_i <= 0
        self.redo_button.disabled = st.hist_i >= len(st.history) - 1
        self.export_button.disabled = st.transfer is None
        res = st.transfer
        if res is None:
            self.info.content = "*no contact yet: retrieve (Memory tab), or click the camera image*"
            return
        tag = "corrected" if res.overridden else "transferred"
        n = len(st.history) - 1 if st.history else 0
        self.info.content = (f"target contact ({tag}): `{np.round(res.c3d, 3).tolist()}` at pixel {np.asarray(res.c2d).tolist()}  \n"
                             f"source {res.source.id} · correction {max(st.hist_i, 0)}/{n}")
