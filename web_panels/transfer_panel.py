"""Transfer panel: what the current transfer is (source, ICP fitness, rotation, scale, stage timings). Its
layers (part clouds, trajectory) are drawn by ``web_panels.view`` and toggled in the Scene tab's layer list.
A transfer that looks wrong (low ICP fitness, an aligned part away from the target part) is flagged."""

from __future__ import annotations

import numpy as np

from web_panels.context import TabContext

LOW_FITNESS = 0.75  # ICP inlier fraction below which the aligned part is shown with a warning
FAR_PART_M = 0.05  # aligned source part centroid this far from the target part's: it lies elsewhere


def transfer_warnings(res) -> list[str]:
    """What looks wrong with a transfer, for the researcher to check before using it: a low ICP fitness, or an
    aligned source part whose centre lies away from the target part (on the cabinet top, say)."""
    out = []
    fit = float(getattr(res, "fitness", 1.0))
    if fit < LOW_FITNESS:
        out.append(f"ICP fitness {fit:.2f} is low (under {LOW_FITNESS:.2f}): the source part may not match this part")
    tgt = np.asarray(getattr(res, "part_points", ()), float).reshape(-1, 3)
    src = np.asarray(getattr(res, "source_part_points", ()), float).reshape(-1, 3)
    if len(tgt) and len(src):
        aligned = (src - np.asarray(res.source.contact, float)) @ np.asarray(res.R, float).T + np.asarray(res.c3d, float)
        d = float(np.linalg.norm(aligned.mean(0) - tgt.mean(0)))
        if d > FAR_PART_M:
            out.append(f"the aligned source part's centre is {100 * d:.0f} cm from the target part's: the "
                       "alignment may have slid onto another surface")
    return out


class TransferPanel:
    def __init__(self, ctx: TabContext, panels: dict):
        self.ctx = ctx
        self.info = ctx.client.gui.add_markdown("*no transfer yet: retrieve in the Memory tab or click a contact*")
        ctx.on("transfer_changed", self.show)
        ctx.on("scene_changed", self.show)

    def show(self) -> None:
        res = self.ctx.state.transfer
        if res is None:
            self.info.content = "*no transfer yet: retrieve in the Memory tab or click a contact*"
            return
        times = ", ".join(f"{k} {1000 * v:.0f} ms" for k, v in res.timings.items())
        warn = transfer_warnings(res)
        self.info.content = (f"task **{res.task}** · source **{res.source.id}** · ICP fitness {res.fitness:.2f} · rotation "
                             f"{res.registration.angle_deg:.1f}° ({res.registration.init} start) · scale {res.scale:.2f}  \n{times}"
                             + "".join(f"  \n**check this transfer:** {w}" for w in warn))
        if warn:
            self.ctx.notify("Check this transfer", warn[0], color="yellow")
