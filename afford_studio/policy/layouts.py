"""The named layouts ``train --layout`` offers: one registry, from which the CLI choices, ``preset``'s validation
and ``bench-policy``'s default list come.

A named layout is a frame (``afford_studio.policy.layout.FRAMES``), an action space (``ACTION_SPACES``), a crop
radius and the world cues of the aligned frame. Adding one is one ``register_layout`` call below; adding a new
frame or action space is one class in ``policy/layout.py``. No torch here, so the CLI can list the names fast.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class NamedLayout:
    """One named choice of frame, action space, crop and cues, with a line saying what it is for."""

    name: str
    frame: str
    action_space: str
    crop_radius: float | None = None
    world_cues: str = ""
    summary: str = ""

    def overrides(self) -> dict[str, Any]:
        """The ``PolicyConfig`` fields this layout sets."""
        return dict(frame=self.frame, action_space=self.action_space, crop_radius=self.crop_radius,
                    world_cues=self.world_cues)


LAYOUTS: dict[str, NamedLayout] = {}


def add_unique(table: dict, name: str, value, what: str):
    """``table[name] = value`` for a name not yet in ``table`` (ValueError naming the ``what`` otherwise)."""
    if name in table:
        raise ValueError(f"{what} {name!r} is already registered")
    table[name] = value
    return value


def register_layout(layout: NamedLayout) -> NamedLayout:
    """Add a named layout (ValueError for a name already taken)."""
    return add_unique(LAYOUTS, layout.name, layout, "layout")


def get_layout(name: str) -> NamedLayout:
    """The named layout ``name``; ValueError naming the choices for an unknown one."""
    if name not in LAYOUTS:
        raise ValueError(f"unknown layout {name!r}; choose one of {tuple(LAYOUTS)}")
    return LAYOUTS[name]


for _l in (
    NamedLayout("paper", "world", "joint", summary="world frame, joint targets: the published policy"),
    NamedLayout("centric", "contact", "tcp", 0.30,
                summary="cloud, TCP and trajectory relative to the contact, a 30 cm ball crop, TCP targets through IK"),
    NamedLayout("aligned", "aligned", "tcp", 0.30,
                summary="centric, the frame turned onto the trajectory: a door hinged on any side looks the same"),
    NamedLayout("aligned_up", "aligned", "tcp", 0.30, "up", summary="aligned, the state also holding the world's up axis"),
    NamedLayout("aligned_world", "aligned", "tcp", 0.30, "up+base",
                summary="aligned_up, plus the robot base's offset from the contact in the frame"),
    NamedLayout("path_up", "aligned", "path", 0.30, "up",
                summary="aligned_up, its actions in coordinates along the trajectory: held doors of any radius alike"),
):
    register_layout(_l)

LAYOUT_NAMES: tuple[str, ...] = tuple(LAYOUTS)
"""Every named layout, in registration order (the CLI's choices, the benchmark's default list)."""
