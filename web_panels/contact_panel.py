"""Contact panel: click the point cloud (ray -> nearest point) or give an image pixel to set or correct the
contact point, drag it with transform controls; shows source and target contacts and their correspondence."""

from __future__ import annotations

import numpy as np

from afford_studio.perception.pointcloud import ray_pick
from web_panels import resources
from web_panels.context import TabContext
from web_panels.draw import SOURCE_COLOR, TARGET_COLOR
from web_panels.memory_panel import PREVIEW_OFFSET


class ContactPanel:
    def __init__(self, ctx: TabContext, panels: dict):
        self.ctx = ctx
        gui = ctx.client.gui
        self.click_mode = gui.add_checkbox("Click the cloud sets the contact", True)
        self.u = gui.add_number("Pixel u", 320, min=0, step=1)
        self.v = gui.add_number("Pixel v", 240, min=0, step=1)
        self.pixel_button = gui.add_button("Set contact from pixel", icon="crosshair")
        self.reset_button = gui.add_button("Back to the transferred contact", icon="arrow-back-up")
        self.info = gui.add_markdown("*no contact yet*")
        self.progress = gui.add_progress_bar(0.0, visible=False, animated=True)
        self.gizmo = None
        self._auto_result = None  # the un-corrected transfer, for reset
        self.last_click = None  # (ray origin, direction) of the last click on the 3D view
        self._cloud = None  # (scene, its world points) for ray picking
        self.pixel_button.on_click(lambda _: self.set_pixel(int(self.u.value), int(self.v.value)))
        self.reset_button.on_click(lambda _: self.reset())
        ctx.client.scene.on_click()(self._on_click)
        ctx.on("transfer_changed", self.draw)
        ctx.on("scene_changed", self._clear)

    def _clear(self) -> None:
        self._auto_result = None
        self.ctx.client.scene.remove_by_name("/contact")
        if self.gizmo is not None:
            self.gizmo.remove()
            self.gizmo = None
        self.info.content = "*no contact yet*"

    # ------------------------------------------------------------------ input
    def _on_click(self, event) -> None:
        self.last_click = (event.ray_origin, event.ray_direction)
        if not self.click_mode.value or self.ctx.state.scene is None or event.ray_origin is None:
            return
        self.pick(event.ray_origin, event.ray_direction)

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
        return self.set_contact(pts[i])

    def set_pixel(self, u: int, v: int):
        st = self.ctx.state
        if st.scene is None:
            self.ctx.error("No scene", "load a scene first")
            return None
        if not (0 <= u < st.scene.width and 0 <= v < st.scene.height):
            self.ctx.error("Pixel outside the image", f"({u}, {v}) is outside {st.scene.width}x{st.scene.height}")
            return None
        return self._override(dict(pixel=(u, v)))

    def set_contact(self, p):
        return self._override(dict(contact=np.asarray(p, dtype=np.float64)))

    def reset(self):
        if self._auto_result is not None:
            self.ctx.state.transfer = self._auto_result
            self.ctx.state.session.contact_override = None
            self.ctx.emit("transfer_changed")

    def _override(self, kw: dict):
        st = self.ctx.state
        prev = st.transfer

        def job(report):
            pipe = resources.pipeline(self.ctx.resources)
            base = prev if prev is not None else pipe.transfer(st.scene, st.session.task)
            return base, pipe.override(base, **kw)

        def done(out):
            base, res = out
            if self._auto_result is None or not base.overridden:
                self._auto_result = base
            with self.ctx.lock:
                st.transfer = res
                st.session.contact_override = res.c3d.tolist()
                st.session.last_transfer = res.summary()
                st.dirty = True
            self.ctx.emit("transfer_changed")

        return self.ctx.run_job("Correct contact", job, on_done=done, progress=self.progress)

    # ------------------------------------------------------------------ drawing
    def draw(self) -> None:
        res = self.ctx.state.transfer
        if res is None:
            return
        s = self.ctx.client.scene
        s.add_icosphere("/contact/target", radius=0.012, color=TARGET_COLOR, position=res.c3d)
        src_c = res.source.contact + PREVIEW_OFFSET
        s.add_icosphere("/contact/source", radius=0.012, color=SOURCE_COLOR, position=src_c)
        s.add_line_segments("/contact/correspondence", np.array([[src_c, res.c3d]], dtype=np.float32),
                            colors=(120, 120, 120), thickness=0.003)
        if self.gizmo is None:
            self.gizmo = s.add_transform_controls("/contact/gizmo", scale=0.12, disable_rotations=True, position=res.c3d)

            @self.gizmo.on_update
            def _(_):
                if self.ctx.jobs.get("Correct contact") is None or self.ctx.jobs["Correct contact"].done():
                    self.set_contact(np.asarray(self.gizmo.position))
        else:
            self.gizmo.position = tuple(res.c3d)
        tag = "corrected" if res.overridden else "transferred"
        self.info.content = (f"target contact ({tag}): `{np.round(res.c3d, 3).tolist()}` at pixel {res.c2d.tolist()}  \n"
                             f"source {res.source.id}: `{np.round(res.source.contact, 3).tolist()}`")
