"""The object generators: one scene-synthesizer procedural asset per category, sized for the Panda.

Every category draws its sizes and handle shapes from the ``numpy.random.Generator`` it is given, scaled
to a *toy kitchen* the Panda can reach (a 0.8-1 m refrigerator, a 0.6-0.75 m range, ...). ``CATEGORIES``
maps a category name to its ``Category`` (part kinds it offers, generator, stand height range, colours).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np


@dataclass(frozen=True)
class Category:
    name: str
    kinds: tuple[str, ...]  # part kinds it offers as targets: "door", "drawer"
    description: str
    make: Callable[[np.random.Generator, str], tuple[Any, dict]]  # (rng, mesh_dir) -> (asset, params)
    stand: tuple[float, float] = (0.0, 0.0)  # stand height range
    colors: tuple[tuple[float, ...], ...] = ((0.7, 0.7, 0.7, 1.0),)


def _u(rng, lo, hi):
    return float(rng.uniform(lo, hi))


def _handle_shape(rng, mesh_dir, kind="any"):
    """Handle style: None (scene-synthesizer's box bar on two standoffs) or a procedural curved bar."""
    if kind == "box" or (kind == "any" and rng.random() < 0.5):
        return None, "box_bar"
    return (
        {
            "straight_ratio": _u(rng, 0.5, 1.0),
            "curvature_ratio": _u(rng, 0.3, 1.0),
            "num_segments_curvature": int(rng.integers(8, 14)),
            "num_segments_cross_section": int(rng.choice([4, 6, 8, 12])),
            "aspect_ratio_cross_section": _u(rng, 0.8, 1.2),
            "tmp_mesh_dir": mesh_dir,
        },
        "curved_bar",
    )


def _make_cabinet(rng, mesh_dir):
    from scene_synthesizer import procedural_assets as pa

    layout = int(rng.integers(0, 4))
    hinge = str(rng.choice(["door_left", "door_right"]))
    if layout == 0:  # single door
        mask, types, w, h = [[0]], [hinge], _u(rng, 0.32, 0.42), _u(rng, 0.45, 0.65)
    elif layout == 1:  # open shelf above a door
        mask, types, w, h = [[0], [1]], ["open", hinge], _u(rng, 0.34, 0.44), _u(rng, 0.6, 0.8)
    elif layout == 2:  # double door
        mask, types, w, h = [[0, 1]], ["door_right", "door_left"], _u(rng, 0.5, 0.64), _u(rng, 0.45, 0.65)
    else:  # door above a drawer
        mask, types, w, h = [[0], [1]], [hinge, "drawer"], _u(rng, 0.34, 0.44), _u(rng, 0.6, 0.8)
    shape, htype = _handle_shape(rng, mesh_dir)
    params = dict(
        width=w, depth=_u(rng, 0.3, 0.4), height=h, compartment_mask=mask, compartment_types=types,
        compartment_heights=[0.3, 0.7] if layout in (1,) else ([0.62, 0.38] if layout == 3 else None),
        handle_width=_u(rng, 0.12, 0.2), handle_height=_u(rng, 0.045, 0.06), handle_depth=_u(rng, 0.016, 0.022),
        handle_offset=None, handle_shape_args=shape, frontboard_thickness=_u(rng, 0.015, 0.025),
    )
    asset = pa.CabinetAsset(**params)
    return asset, {**params, "handle_type": htype, "layout": layout}


def _make_flap_cabinet(rng, mesh_dir):
    """A cabinet whose door is a bottom-hinged flap (a drop-front sideboard or hutch): alone, under an open
    shelf, or above a drawer. The one training category with drop-down doors (the extended protocol)."""
    from scene_synthesizer import procedural_assets as pa

    layout = int(rng.integers(0, 3))
    if layout == 0:  # a flap alone
        mask, types, h, heights = [[0]], ["door_top"], _u(rng, 0.32, 0.45), None
    elif layout == 1:  # open shelf above a flap
        mask, types, h, heights = [[0], [1]], ["open", "door_top"], _u(rng, 0.5, 0.65), [0.4, 0.6]
    else:  # flap above a drawer
        mask, types, h, heights = [[0], [1]], ["door_top", "drawer"], _u(rng, 0.5, 0.65), [0.65, 0.35]
    shape, htype = _handle_shape(rng, mesh_dir)
    params = dict(
        width=_u(rng, 0.4, 0.58), depth=_u(rng, 0.3, 0.4), height=h, compartment_mask=mask,
        compartment_types=types, compartment_heights=heights,
        handle_width=_u(rng, 0.12, 0.2), handle_height=_u(rng, 0.045, 0.06), handle_depth=_u(rng, 0.016, 0.022),
        handle_offset=None, handle_shape_args=shape, frontboard_thickness=_u(rng, 0.015, 0.025),
    )
    asset = pa.CabinetAsset(**params)  # "door_top": the door opens at its top edge (hinge along the bottom)
    return asset, {**params, "handle_type": htype, "layout": layout}


def _make_drawer_cabinet(rng, mesh_dir):
    from scene_synthesizer import procedural_assets as pa

    rows = int(rng.integers(2, 5))
    cols = int(rng.integers(1, 3))
    w = _u(rng, 0.38, 0.5) * (1.0 if cols == 1 else 1.5)
    h = _u(rng, 0.16, 0.2) * rows
    mask = [[r * cols + c for c in range(cols)] for r in range(rows)]
    types = ["drawer"] * (rows * cols)
    shape, htype = _handle_shape(rng, mesh_dir)
    params = dict(
        width=w, depth=_u(rng, 0.32, 0.42), height=h, compartment_mask=mask, compartment_types=types,
        handle_width=_u(rng, 0.1, 0.18), handle_height=_u(rng, 0.045, 0.06), handle_depth=_u(rng, 0.016, 0.022),
        handle_shape_args=shape, frontboard_thickness=_u(rng, 0.015, 0.025),
    )
    asset = pa.CabinetAsset(**params)
    return asset, {**params, "handle_type": htype, "rows": rows, "cols": cols}


def _make_base_cabinet(rng, mesh_dir):
    from scene_synthesizer import procedural_assets as pa

    n_h = int(rng.integers(1, 3))
    shape, htype = _handle_shape(rng, mesh_dir)
    lower = [("door_right", "door_left"), ("door_left",), ("door_right",)][int(rng.integers(0, 3))]
    params = dict(
        width=_u(rng, 0.42, 0.6), depth=_u(rng, 0.35, 0.45), height=_u(rng, 0.6, 0.75),
        num_drawers_horizontal=n_h, num_drawers_vertical=1, lower_compartment_types=lower,
        drawer_height=_u(rng, 0.13, 0.18), foot_panel_height=_u(rng, 0.03, 0.06), frontboard_thickness=0.02,
        handle_width=_u(rng, 0.1, 0.16), handle_height=_u(rng, 0.045, 0.06), handle_depth=_u(rng, 0.016, 0.022),
        handle_shape_args=shape,
    )
    asset = pa.BaseCabinetAsset(**params)
    return asset, {**params, "handle_type": htype}


def _make_wall_cabinet(rng, mesh_dir):
    from scene_synthesizer import procedural_assets as pa

    shape, htype = _handle_shape(rng, mesh_dir)
    double = rng.random() < 0.6
    h = _u(rng, 0.4, 0.55)
    params = dict(
        width=_u(rng, 0.5, 0.62) if double else _u(rng, 0.3, 0.4), depth=_u(rng, 0.25, 0.32),
        height=h,
        compartment_types=("door_right", "door_left") if double else (str(rng.choice(["door_left", "door_right"])),),
        num_shelves=int(rng.integers(1, 3)),
        handle_width=_u(rng, 0.1, 0.16), handle_height=_u(rng, 0.045, 0.06), handle_depth=_u(rng, 0.016, 0.022),
        handle_offset=(-(h / 2 - _u(rng, 0.09, 0.14)), 0.05), handle_shape_args=shape,
    )
    asset = pa.WallCabinetAsset(**params)
    return asset, {**params, "handle_type": htype}


def _make_microwave(rng, mesh_dir):
    from scene_synthesizer import procedural_assets as pa

    w = _u(rng, 0.42, 0.55)
    h = _u(rng, 0.26, 0.34)
    params = dict(
        width=w, depth=_u(rng, 0.3, 0.38), height=h, thickness=_u(rng, 0.025, 0.035),
        display_panel_width=_u(rng, 0.09, 0.13), handle_left=bool(rng.random() < 0.5),
        handle_depth=_u(rng, 0.045, 0.06), handle_thickness=_u(rng, 0.017, 0.022),
        handle_length=h * _u(rng, 0.55, 0.8), handle_straight_ratio=_u(rng, 0.4, 0.9),
        handle_curvature_ratio=_u(rng, 0.4, 1.0), handle_num_segments_cross_section=int(rng.choice([4, 6, 8, 12])),
        handle_num_segments_curvature=int(rng.integers(6, 12)), handle_aspect_ratio_cross_section=_u(rng, 0.8, 1.2),
        tmp_mesh_dir=mesh_dir,
    )
    asset = pa.MicrowaveAsset(**params)
    return asset, {**params, "handle_type": "curved_bar"}


def _make_refrigerator(rng, mesh_dir):
    from scene_synthesizer import procedural_assets as pa

    h = _u(rng, 0.85, 1.0)
    params = dict(
        width=_u(rng, 0.4, 0.48), depth=_u(rng, 0.4, 0.48), height=h, freezer_compartment_height=h * _u(rng, 0.3, 0.36),
        thickness=_u(rng, 0.03, 0.045), num_shelves=int(rng.integers(2, 4)), num_door_shelves=2, door_shelf_depth=0.06,
        handle_left=bool(rng.random() < 0.5), handle_vertical=True, handle_length=_u(rng, 0.16, 0.26),
        handle_thickness=_u(rng, 0.017, 0.022), handle_depth=_u(rng, 0.045, 0.06),
        handle_offset=(_u(rng, 0.03, 0.05), _u(rng, 0.04, 0.08), 0.0),
        handle_shape_args={
            "straight_ratio": _u(rng, 0.5, 0.9), "curvature_ratio": _u(rng, 0.4, 1.0),
            "num_segments_cross_section": int(rng.choice([4, 6, 8, 12])), "num_segments_curvature": int(rng.integers(8, 14)),
            "aspect_ratio_cross_section": _u(rng, 0.8, 1.2), "tmp_mesh_dir": mesh_dir,
        },
    )
    asset = pa.RefrigeratorAsset(**params)
    return asset, {**params, "handle_type": "curved_bar"}


def _appliance_handle(rng, mesh_dir):
    return {
        "straight_ratio": _u(rng, 0.6, 0.95), "curvature_ratio": _u(rng, 0.4, 1.0),
        "num_segments_cross_section": int(rng.choice([4, 6, 8, 12])), "num_segments_curvature": int(rng.integers(8, 14)),
        "aspect_ratio_cross_section": _u(rng, 0.8, 1.2), "tmp_mesh_dir": mesh_dir,
    }


def _make_oven(rng, mesh_dir):
    from scene_synthesizer import procedural_assets as pa

    h = _u(rng, 0.62, 0.74)
    storage = _u(rng, 0.12, 0.16)
    w = _u(rng, 0.45, 0.58)
    params = dict(
        width=w, depth=_u(rng, 0.4, 0.48), height=h, control_panel_height=_u(rng, 0.06, 0.09),
        oven_height=h * _u(rng, 0.55, 0.62), storage_height=storage, stove_plate_radius=_u(rng, 0.05, 0.08),
        wall_thickness=0.02, handle_length=w * _u(rng, 0.5, 0.75), handle_thickness=_u(rng, 0.017, 0.022),
        handle_depth=_u(rng, 0.045, 0.06), handle_offset=_u(rng, 0.03, 0.05),
        handle_shape_args=_appliance_handle(rng, mesh_dir),
    )
    asset = pa.RangeAsset(**params)
    return asset, {**params, "handle_type": "curved_bar"}


def _make_dishwasher(rng, mesh_dir):
    from scene_synthesizer import procedural_assets as pa

    h = _u(rng, 0.6, 0.72)
    w = _u(rng, 0.42, 0.55)
    params = dict(
        width=w, depth=_u(rng, 0.4, 0.48), height=h, control_panel_height=_u(rng, 0.06, 0.09),
        foot_panel_height=_u(rng, 0.03, 0.05), wall_thickness=0.02, door_thickness=_u(rng, 0.03, 0.045),
        basket_height=0.1, basket_z_offset=(-0.07, 0.01),
        handle_length=w * _u(rng, 0.45, 0.7), handle_thickness=_u(rng, 0.017, 0.022),
        handle_depth=_u(rng, 0.045, 0.06), handle_offset=_u(rng, 0.03, 0.05),
        handle_shape_args=_appliance_handle(rng, mesh_dir),
    )
    asset = pa.DishwasherAsset(**params)
    return asset, {**params, "handle_type": "curved_bar"}


def _make_kitchen_island(rng, mesh_dir):
    from scene_synthesizer import procedural_assets as pa

    shape, htype = _handle_shape(rng, mesh_dir)
    params = dict(
        width=_u(rng, 0.7, 0.9), depth=_u(rng, 0.5, 0.6), height=_u(rng, 0.6, 0.72), depth_storage=_u(rng, 0.3, 0.36),
        depth_side_storage=_u(rng, 0.06, 0.1), countertop_thickness=_u(rng, 0.025, 0.04),
        handle_width=_u(rng, 0.1, 0.16), handle_height=_u(rng, 0.045, 0.06), handle_depth=_u(rng, 0.016, 0.022),
        handle_offset=(0.12, 0.04), handle_shape_args=shape,
    )
    asset = pa.KitchenIslandAsset(**params)
    return asset, {**params, "handle_type": htype}


CATEGORIES: dict[str, Category] = {
    c.name: c
    for c in [
        Category("cabinet", ("door",), "floor cabinet: single/double doors, open shelf or drawer", _make_cabinet,
                 colors=((0.76, 0.6, 0.42, 1.0), (0.85, 0.85, 0.82, 1.0), (0.45, 0.55, 0.6, 1.0))),
        Category("wall_cabinet", ("door",), "wall-mounted cabinet on a stand, one or two doors", _make_wall_cabinet,
                 stand=(0.25, 0.32), colors=((0.9, 0.9, 0.88, 1.0), (0.6, 0.45, 0.3, 1.0))),
        Category("flap_cabinet", ("door",), "sideboard with a drop-down flap door (hinged at the bottom)",
                 _make_flap_cabinet, stand=(0.1, 0.3),
                 colors=((0.55, 0.4, 0.28, 1.0), (0.88, 0.87, 0.84, 1.0), (0.4, 0.5, 0.45, 1.0))),
        Category("drawer_cabinet", ("drawer",), "dresser: 2-4 rows x 1-2 columns of drawers", _make_drawer_cabinet,
                 colors=((0.62, 0.45, 0.3, 1.0), (0.9, 0.88, 0.82, 1.0), (0.35, 0.45, 0.4, 1.0))),
        Category("base_cabinet", ("drawer", "door"), "kitchen base cabinet: drawers over doors", _make_base_cabinet,
                 colors=((0.92, 0.92, 0.9, 1.0), (0.55, 0.6, 0.7, 1.0))),
        Category("microwave", ("door",), "microwave on a stand, side-hinged door with a curved bar", _make_microwave,
                 stand=(0.32, 0.4), colors=((0.2, 0.2, 0.22, 1.0), (0.85, 0.85, 0.85, 1.0))),
        Category("refrigerator", ("door",), "toy-sized refrigerator (0.85-1 m), freezer above the main door",
                 _make_refrigerator, colors=((0.95, 0.95, 0.95, 1.0), (0.75, 0.77, 0.8, 1.0))),
        Category("oven", ("door", "drawer"), "range on a plinth: drop-down oven door, storage drawer, stove plates",
                 _make_oven, stand=(0.13, 0.17), colors=((0.15, 0.15, 0.16, 1.0), (0.8, 0.8, 0.82, 1.0))),
        Category("dishwasher", ("door",), "dishwasher: drop-down door, baskets", _make_dishwasher,
                 colors=((0.8, 0.81, 0.83, 1.0), (0.25, 0.25, 0.27, 1.0))),
        Category("kitchen_island", ("drawer", "door"), "kitchen island: drawers, doors and open shelves under a top",
                 _make_kitchen_island, colors=((0.5, 0.35, 0.25, 1.0), (0.88, 0.88, 0.86, 1.0))),
    ]
}


def categories() -> list[str]:
    return list(CATEGORIES)
