"""Tab order of the panels after the scene panel: (key, title, icon, factory(ctx, panels))."""

from __future__ import annotations

PANELS: list[tuple[str, str, str, object]] = []
