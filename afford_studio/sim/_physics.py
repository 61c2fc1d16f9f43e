"""Physics settings of catalog objects in SAPIEN: joint damping, closing springs, grippy handles."""

from __future__ import annotations

import numpy as np
import sapien

# Friction of finger pads and of the target part (rubber on plastic-ish); restitution 0.
GRIP_MATERIAL = (2.0, 2.0, 0.0)
DOOR_DAMPING = 0.5  # N m s / rad
DRAWER_DAMPING = 5.0  # N s / m
DROP_DOOR_SPRING = 12.0  # N m / rad toward closed, so a drop-down door does not fall open by itself


def configure_object(art, asset) -> None:
    """Passive drives on every object joint: damping, and a closing spring on doors hinged about a
    horizontal axis (oven, dishwasher) whose weight would otherwise open them."""
    by_joint = {p.joint: p for p in asset.parts.values()}
    for j in art.get_active_joints():
        p = by_joint.get(j.get_name())
        if j.get_type() == "prismatic":
            j.set_drive_properties(0.0, DRAWER_DAMPING, 1e4)
        else:
            horizontal = p is not None and abs(np.asarray(p.axis)[2]) < 0.5
            j.set_drive_properties(DROP_DOOR_SPRING if horizontal else 0.0, DOOR_DAMPING, 1e4)
        j.set_drive_target(0.0)
        j.set_drive_velocity_target(0.0)
        j.set_friction(0.0)


def high_friction(sim, art, part_link: str, finger_links) -> None:
    """High-friction material on the target part's link and on the Panda's fingers."""
    mat = sapien.physx.PhysxMaterial(*GRIP_MATERIAL)
    links = [l for l in art.get_links() if l.get_name() == part_link]
    links += [l for l in sim.robot.get_links() if l.get_name() in finger_links]
    for link in links:
        for shape in link.get_collision_shapes():
            shape.set_physical_material(mat)
