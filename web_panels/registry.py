"""Tab order of the panels after the scene panel: (key, title, icon, factory(ctx, panels))."""

from __future__ import annotations


def _memory(ctx, panels):
    from web_panels.memory_panel import MemoryPanel

    return MemoryPanel(ctx, panels)


def _contact(ctx, panels):
    from web_panels.contact_panel import ContactPanel
    from web_panels.transfer_panel import TransferPanel

    contact = ContactPanel(ctx, panels)
    ctx.client.gui.add_markdown("---\n**Transfer**")
    panels["transfer"] = TransferPanel(ctx, panels)
    return contact


def _samples(ctx, panels):
    from web_panels.samples_panel import SamplesPanel

    return SamplesPanel(ctx, panels)


def _rollout(ctx, panels):
    from web_panels.rollout_panel import RolloutPanel

    return RolloutPanel(ctx, panels)


def _demos(ctx, panels):
    from web_panels.demos_panel import DemosPanel

    return DemosPanel(ctx, panels)


def _session(ctx, panels):
    from web_panels.session_panel import SessionPanel

    return SessionPanel(ctx, panels, ctx.sessions, ctx.live_tabs)


PANELS: list[tuple[str, str, str, object]] = [
    ("memory", "Memory", "database", _memory),
    ("contact", "Transfer", "hand-click", _contact),
    ("samples", "Samples", "chart-dots", _samples),
    ("rollout", "Rollout", "robot", _rollout),
    ("demos", "Demos", "movie", _demos),
    ("session", "Session", "device-floppy", _session),
]
