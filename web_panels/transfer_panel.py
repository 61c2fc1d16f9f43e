"""Transfer panel: what the current transfer is (source, ICP fitness, rotation, scale, stage timings). Its
layers (part clouds, trajectory) are drawn by ``web_panels.view`` and toggled in the Scene tab's layer list.
A transfer that looks wrong (low ICP fitness, an aligned part away from the target part) is flagged."""

from __future__ import annotations

from web_panels.context import TabContext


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
        warn = res.warnings()
        self.info.content = (f"task **{res.task}** · source **{res.source.id}** · ICP fitness {res.fitness:.2f} · rotation "
                             f"{res.registration.angle_deg:.1f}° ({res.registration.init} start) · scale {res.scale:.2f}  \n"
                             f"motion: {res.motion_text()}  \n{times}"
                             + "".join(f"  \n**check this transfer:** {w}" for w in warn))
        if warn:
            self.ctx.notify("Check this transfer", warn[0], color="yellow")

