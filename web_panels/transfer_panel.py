"""Transfer panel: source and target part clouds, the ICP alignment and fitness, and the transferred
trajectory as a 3D polyline with its waypoints; redrawn on every correction."""

from __future__ import annotations

import numpy as np

from web_panels.context import TabContext
from web_panels.draw import SOURCE_COLOR, TARGET_COLOR, TRAJ_COLOR, polyline_segments, subsample


class TransferPanel:
    def __init__(self, ctx: TabContext, panels: dict):
        self.ctx = ctx
        gui = ctx.client.gui
        self.show_parts = gui.add_checkbox("Show part clouds", True)
        self.show_aligned = gui.add_checkbox("Show source part aligned by ICP", True)
        self.info = gui.add_markdown("*no transfer yet: retrieve in the Memory tab or click a contact*")
        self.show_parts.on_update(lambda _: self.draw())
        self.show_aligned.on_update(lambda _: self.draw())
        ctx.on("transfer_changed", self.draw)
        ctx.on("scene_changed", lambda: ctx.client.scene.remove_by_name("/transfer"))

    def draw(self) -> None:
        res = self.ctx.state.transfer
        s = self.ctx.client.scene
        if res is None:
            return
        if self.show_parts.value and len(res.part_points):
            p, _ = subsample(np.asarray(res.part_points), None, 8000)
            s.add_point_cloud("/transfer/target_part", points=p.astype(np.float32), colors=TARGET_COLOR, point_size=0.005)
        else:
            s.remove_by_name("/transfer/target_part")
        if self.show_aligned.value and len(res.source_part_points):
            q, _ = subsample(np.asarray(res.source_part_points), None, 8000)
            aligned = (q - res.source.contact) @ np.asarray(res.R).T + res.c3d
            s.add_point_cloud("/transfer/source_part_aligned", points=aligned.astype(np.float32), colors=SOURCE_COLOR, point_size=0.004)
        else:
            s.remove_by_name("/transfer/source_part_aligned")
        tau = np.asarray(res.tau)
        s.add_line_segments("/transfer/trajectory", polyline_segments(tau), colors=TRAJ_COLOR, thickness=0.008)
        for i, w in enumerate(tau):
            s.add_icosphere(f"/transfer/waypoints/{i}", radius=0.007, color=TRAJ_COLOR, position=w)
        t = res.timings
        times = ", ".join(f"{k} {1000 * v:.0f} ms" for k, v in t.items())
        self.info.content = (f"source **{res.source.id}** · ICP fitness {res.fitness:.2f} · rotation "
                             f"{res.registration.angle_deg:.1f}° ({res.registration.init} start) · scale {res.scale:.2f}  \n{times}")
