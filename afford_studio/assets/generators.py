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


def _make_bar_door_cabinet(rng, mesh_dir):
    """A cabinet whose side-hinged doors open by horizontal bars: one door (hinged left or right), two doors
    meeting in the middle, or a door under an open shelf, on the floor or on a low stand. Each bar lies across
    its door's top or bottom part, moved toward the free edge; the doors are portrait (1.6-2.6 times as tall
    as wide). A training generator (``TaskSpec.handle_train``): no other training generator holds a
    side-hinged door by a horizontal bar."""
    from scene_synthesizer import procedural_assets as pa

    from afford_studio.assets import construction

    layout = int(rng.integers(0, 3))
    side = str(rng.choice(["door_left", "door_right"]))
    door_w = _u(rng, 0.24, 0.34)
    door_h = door_w * _u(rng, 1.6, 2.6)
    if layout == 0:  # one door
        W, mask, types, heights = door_w, [[0]], [side], None
    elif layout == 1:  # two doors meeting in the middle
        W, mask, types, heights = 2 * door_w, [[0, 1]], ["door_right", "door_left"], None
    else:  # an open shelf over one door
        shelf = _u(rng, 0.14, 0.22)
        W, mask, types, heights = door_w, [[0], [1]], ["open", side], [shelf, door_h]
    H = door_h + (heights[0] if heights else 0.0)
    shape, htype = _handle_shape(rng, mesh_dir)
    params = dict(
        width=W, depth=_u(rng, 0.3, 0.4), height=H, compartment_mask=mask, compartment_types=types,
        compartment_heights=heights, handle_width=_u(rng, 0.1, 0.16), handle_height=_u(rng, 0.045, 0.06),
        handle_depth=_u(rng, 0.016, 0.022), handle_offset=None, handle_shape_args=shape,
        frontboard_thickness=_u(rng, 0.015, 0.025),
    )
    asset = pa.CabinetAsset(**params)
    up = _u(rng, 0.55, 0.9) * (1.0 if rng.random() < 0.75 else -1.0)  # mostly across the top
    across = _u(rng, 0.25, 0.85)
    for j in asset._model.robot.joints:
        if j.child.startswith("door_"):  # axis +z: hinge on the right, free edge on the left (-x)
            construction.place_handles(asset, [j.child], vertical=False, shift=(-across if j.axis[2] > 0 else across, up))
    return asset, {**params, "handle_type": htype, "layout": layout, "bar_up": up, "bar_across": across}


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


# ----------------------------------------------------------------------------- object families
# Cabinet families of our own construction (``assets/families.py`` groups them for leave-one-family-out
# evaluation; no task split uses them). Each is built on ``CabinetAsset`` (plus the model edits of
# ``assets/construction.py`` where its parameters stop) and differs from the categories above in how its
# front is laid out or where and how its handles sit, not only in size.


def _front_thickness(rng) -> tuple[float, str]:
    """Thin (8-12 mm) or thick (30-45 mm) fronts, half each: the fronts' thickness is one of the things
    the families vary (the categories above use 15-25 mm)."""
    if rng.random() < 0.5:
        return _u(rng, 0.008, 0.012), "thin"
    return _u(rng, 0.03, 0.045), "thick"


def _box_handle_dims(rng, width_lo=0.1, width_hi=0.16):
    return dict(handle_width=_u(rng, width_lo, width_hi), handle_height=_u(rng, 0.045, 0.06),
                handle_depth=_u(rng, 0.016, 0.022))


def _partition(rng, r0: int, r1: int, c0: int, c1: int, out: list, depth: int = 0) -> None:
    """Recursive split of the grid rectangle rows [r0, r1) x columns [c0, c1) at random grid lines into
    leaf rectangles (appended to ``out``); a rectangle of several cells stops splitting with probability 0.3
    (never at the top level)."""
    nr, nc = r1 - r0, c1 - c0
    if (nr == 1 and nc == 1) or (depth > 0 and rng.random() < 0.3):
        out.append((r0, r1, c0, c1))
        return
    dirs = (["rows"] if nr > 1 else []) + (["cols"] if nc > 1 else [])
    if str(rng.choice(dirs)) == "rows":
        k = int(rng.integers(r0 + 1, r1))
        _partition(rng, r0, k, c0, c1, out, depth + 1)
        _partition(rng, k, r1, c0, c1, out, depth + 1)
    else:
        k = int(rng.integers(c0 + 1, c1))
        _partition(rng, r0, r1, c0, k, out, depth + 1)
        _partition(rng, r0, r1, k, c1, out, depth + 1)


def _mixed_layout(rng, rows: int, cols: int, row_h: np.ndarray, col_w: np.ndarray):
    """Mask and types of a recursively partitioned front: short leaves become drawers, tall ones side-hinged
    doors (hinged on the cabinet's outer side where they touch it), tiny or over-wide ones open shelves.
    Retries until the front has a door and a drawer at a height the arm reaches; None when 20 partitions
    of this grid had none (the caller draws another grid). (No drop-down flaps:
    under a drawer's handle they block the steep approach the expert needs for them.)"""
    for _ in range(20):
        leaves: list = []
        _partition(rng, 0, rows, 0, cols, leaves)
        mask = np.zeros((rows, cols), dtype=int)
        types = []
        for i, (r0, r1, c0, c1) in enumerate(leaves):
            mask[r0:r1, c0:c1] = i
            h, w = float(row_h[r0:r1].sum()), float(col_w[c0:c1].sum())
            if w < 0.18 or h < 0.14:
                types.append("open")
            elif h <= 0.27:
                types.append("drawer")
            elif w > 0.55:
                types.append("open")  # too wide for one door of this family (wide doors are their own family)
            elif c0 == 0 and c1 < cols:
                types.append("door_right")  # hinge on the cabinet's left side
            elif c1 == cols and c0 > 0:
                types.append("door_left")
            else:
                types.append(str(rng.choice(["door_left", "door_right"])))
        # a drawer and a door whose handles (at the leaf's middle) the arm reaches: 0.22-0.75 m up
        tops = np.concatenate([[0.0], np.cumsum(row_h)])  # rows are counted from the top
        H = float(tops[-1])
        reach = [0.22 <= H - 0.5 * (tops[r0] + tops[r1]) <= 0.75 for r0, r1, _, _ in leaves]
        if (any(ok and t == "drawer" for ok, t in zip(reach, types))
                and any(ok and t in ("door_left", "door_right") for ok, t in zip(reach, types))):
            return mask.tolist(), types, leaves
    return None


def _make_mixed_cabinet(rng, mesh_dir):
    """A front recursively partitioned on a 3-4 x 2-3 grid of uneven rows and columns: a mix of drawers,
    side-hinged doors and open shelves, as a carpenter would lay out a sideboard."""
    from scene_synthesizer import procedural_assets as pa

    for _ in range(20):
        rows, cols = int(rng.integers(3, 5)), int(rng.integers(2, 4))
        H, W = _u(rng, 0.62, 0.86), _u(rng, 0.5, 0.78)
        rel_h, rel_w = rng.uniform(0.7, 1.3, rows), rng.uniform(0.75, 1.25, cols)
        row_h, col_w = rel_h / rel_h.sum() * H, rel_w / rel_w.sum() * W
        layout = _mixed_layout(rng, rows, cols, row_h, col_w)
        if layout is not None:
            break
    else:
        raise RuntimeError("no grid with a reachable door and drawer in 20 draws")
    mask, types, leaves = layout
    front, fkind = _front_thickness(rng)
    shape, htype = _handle_shape(rng, mesh_dir)
    params = dict(
        width=W, depth=_u(rng, 0.34, 0.42), height=H, compartment_mask=mask, compartment_types=types,
        compartment_heights=rel_h.tolist(), compartment_widths=rel_w.tolist(),
        **_box_handle_dims(rng, 0.1, 0.14), handle_offset=None, handle_shape_args=shape, frontboard_thickness=front,
    )
    asset = pa.CabinetAsset(**params)
    return asset, {**params, "handle_type": htype, "front": fkind, "grid": [rows, cols],
                   "leaves": [list(map(int, l)) for l in leaves]}


def _make_sink_cabinet(rng, mesh_dir):
    """A sink base: double doors (or one door when narrow) under a countertop with a sink cut-out, basin
    and faucet, usually with a false drawer front (a fixed board) between the doors and the countertop.
    Door handles are vertical bars near the doors' top and meeting edges, or horizontal bars across the
    doors' top (turned on the built model)."""
    from scene_synthesizer import procedural_assets as pa

    from afford_studio.assets import construction

    double = rng.random() < 0.75
    W = _u(rng, 0.5, 0.7) if double else _u(rng, 0.34, 0.44)
    H, D = _u(rng, 0.58, 0.72), _u(rng, 0.36, 0.44)
    false_front = rng.random() < 0.7
    ff = _u(rng, 0.09, 0.13)
    doors = ["door_right", "door_left"] if double else [str(rng.choice(["door_left", "door_right"]))]
    if false_front:
        mask = [[0] * len(doors), list(range(1, len(doors) + 1))]
        types, heights = ["closed", *doors], [ff, H - ff]
    else:
        mask, types, heights = [list(range(len(doors)))], doors, None
    front, fkind = _front_thickness(rng)
    shape, htype = _handle_shape(rng, mesh_dir)
    dims = _box_handle_dims(rng, 0.1, 0.15)
    door_h = H - (ff if false_front else 0.0)
    # vertical bars: near the top of the door (its centre 0.06-0.1 m plus half the bar below the top edge)
    drop = _u(rng, 0.06, 0.1) + dims["handle_width"] / 2
    params = dict(
        width=W, depth=D, height=H, compartment_mask=mask, compartment_types=types, compartment_heights=heights,
        **dims, handle_offset=(door_h / 2 - drop, _u(rng, 0.03, 0.06)), handle_shape_args=shape,
        frontboard_thickness=front,
    )
    asset = pa.CabinetAsset(**params)
    horizontal = rng.random() < 0.35
    if horizontal:  # a horizontal bar across the door's top, toward its free (handle) edge
        up, across = _u(rng, 0.6, 0.9), _u(rng, 0.3, 0.8)
        for j in asset._model.robot.joints:
            if j.child.startswith("door_"):  # axis +z: hinge on the right, free edge on the left (-x)
                construction.place_handles(asset, [j.child], vertical=False,
                                           shift=(-across if j.axis[2] > 0 else across, up))
    sink_w, sink_d = _u(rng, 0.26, 0.36), _u(rng, 0.2, 0.26)
    basin = (ff - 0.025) if false_front else _u(rng, 0.08, 0.12)  # below the top board: above the shelf
    slab = _u(rng, 0.025, 0.04)
    top = construction.add_countertop(
        asset, W, D, H, thickness=slab, overhang_front=_u(rng, 0.01, 0.03), overhang_side=_u(rng, 0.0, 0.02),
        front_thickness=front, sink=(sink_w, sink_d, basin + slab),
    )
    return asset, {**params, "handle_type": htype, "front": fkind, "false_front": false_front,
                   "horizontal_handles": horizontal, **top}


def _make_tall_cabinet(rng, mesh_dir):
    """A pantry: tall narrow side-hinged doors (0.9-1.15 m, 2.5-4 times as tall as wide), one, two side by
    side, or one over a bottom drawer, with long vertical bars placed at the height the arm reaches best
    (0.42-0.62 m), not at the door's middle."""
    from scene_synthesizer import procedural_assets as pa

    layout = int(rng.integers(0, 3))
    H = _u(rng, 0.9, 1.15)
    hinge = str(rng.choice(["door_left", "door_right"]))
    drawer_h = 0.0
    if layout == 0:  # one tall door
        W, mask, types, heights = H / _u(rng, 3.0, 4.0), [[0]], [hinge], None
    elif layout == 1:  # two tall doors side by side
        W, mask, types, heights = 2 * H / _u(rng, 3.2, 4.2), [[0, 1]], ["door_right", "door_left"], None
    else:  # a tall door over a drawer
        drawer_h = _u(rng, 0.15, 0.2)
        W, mask, types, heights = H / _u(rng, 2.5, 3.5), [[0], [1]], [hinge, "drawer"], [H - drawer_h, drawer_h]
    door_mid = drawer_h + (H - drawer_h) / 2
    grip_z = _u(rng, 0.42, 0.62)
    front, fkind = _front_thickness(rng)
    shape, htype = _handle_shape(rng, mesh_dir)
    params = dict(
        width=W, depth=_u(rng, 0.32, 0.4), height=H, compartment_mask=mask, compartment_types=types,
        compartment_heights=heights, handle_width=_u(rng, 0.18, 0.3), handle_height=_u(rng, 0.045, 0.06),
        handle_depth=_u(rng, 0.016, 0.022), handle_offset=(grip_z - door_mid, _u(rng, 0.03, 0.05)),
        handle_shape_args=shape, frontboard_thickness=front,
    )
    asset = pa.CabinetAsset(**params)
    return asset, {**params, "handle_type": htype, "front": fkind, "layout": layout}


def _make_vertical_handle_dresser(rng, mesh_dir):
    """A dresser of 2-3 rows x 1-3 columns of drawers whose handles are not the centred horizontal bar of
    ``drawer_cabinet``: vertical bars (centred, or near the front's inner or outer edge) or horizontal bars
    moved off-centre, sideways and/or up. ``CabinetAsset`` always centres drawer handles horizontally, so
    the handles are re-placed on the built model (``construction.place_handles``)."""
    from scene_synthesizer import procedural_assets as pa

    from afford_studio.assets import construction

    rows, cols = int(rng.integers(2, 4)), int(rng.integers(1, 4))
    row_h = _u(rng, 0.21, 0.27)
    W = _u(rng, 0.36, 0.46) * {1: 1.0, 2: 1.5, 3: 2.0}[cols]
    H = row_h * rows
    mask = [[r * cols + c for c in range(cols)] for r in range(rows)]
    style = str(rng.choice(["vertical", "vertical_edge", "offset"]))
    front, fkind = _front_thickness(rng)
    shape, htype = _handle_shape(rng, mesh_dir)
    handle_w = _u(rng, 0.12, min(0.17, row_h - 0.05)) if style != "offset" else _u(rng, 0.1, 0.16)
    params = dict(
        width=W, depth=_u(rng, 0.34, 0.42), height=H, compartment_mask=mask, compartment_types=["drawer"] * (rows * cols),
        handle_width=handle_w, handle_height=_u(rng, 0.045, 0.06), handle_depth=_u(rng, 0.016, 0.022),
        handle_shape_args=shape, frontboard_thickness=front,
    )
    asset = pa.CabinetAsset(**params)
    side = float(rng.choice([-1.0, 1.0]))
    up = _u(rng, 0.0, 0.6)
    shifts = {}
    for r in range(rows):
        for c in range(cols):
            if style == "vertical":
                sx = 0.0
            elif style == "vertical_edge":  # toward the dresser's middle on multi-column fronts
                sx = _u(rng, 0.75, 1.0) * (side if cols == 1 else (np.sign((cols - 1) / 2 - c) or side))
            else:
                sx = _u(rng, 0.5, 0.9) * side
            shifts[f"drawer_{c}_{r}"] = (float(sx), up if style == "offset" else 0.0)
    for name, sh in shifts.items():
        construction.place_handles(asset, [name], vertical=style != "offset", shift=sh)
    return asset, {**params, "handle_type": htype, "front": fkind, "rows": rows, "cols": cols, "style": style,
                   "handle_shifts": shifts}


def _make_wide_door_cabinet(rng, mesh_dir):
    """One wide side-hinged door whose handle sits 0.42-0.6 m from the hinge (the catalog's other doors:
    0.25-0.4 m), alone, over a drawer row or over an open shelf; the handle is raised toward the arm's
    best height."""
    from scene_synthesizer import procedural_assets as pa

    layout = int(rng.integers(0, 3))
    radius = _u(rng, 0.42, 0.6)
    edge = _u(rng, 0.03, 0.06)
    dims = _box_handle_dims(rng, 0.1, 0.16)
    W = radius + edge + dims["handle_depth"] / 2 + 0.02  # hinge to bar centre = radius (the front: W - 2 walls)
    hinge = str(rng.choice(["door_left", "door_right"]))
    lower_h = 0.0
    if layout == 0:
        H, mask, types, heights = _u(rng, 0.45, 0.65), [[0]], [hinge], None
    elif layout == 1:
        lower_h = _u(rng, 0.15, 0.2)
        H = _u(rng, 0.4, 0.55) + lower_h
        mask, types, heights = [[0], [1]], [hinge, "drawer"], [H - lower_h, lower_h]
    else:
        lower_h = _u(rng, 0.15, 0.22)
        H = _u(rng, 0.4, 0.55) + lower_h
        mask, types, heights = [[0], [1]], [hinge, "open"], [H - lower_h, lower_h]
    door_mid = lower_h + (H - lower_h) / 2
    grip_z = min(_u(rng, 0.38, 0.52), H - 0.04 - dims["handle_width"] / 2)
    front, fkind = _front_thickness(rng)
    shape, htype = _handle_shape(rng, mesh_dir)
    params = dict(
        width=W, depth=_u(rng, 0.34, 0.42), height=H, compartment_mask=mask, compartment_types=types,
        compartment_heights=heights, **dims, handle_offset=(grip_z - door_mid, edge), handle_shape_args=shape,
        frontboard_thickness=front,
    )
    asset = pa.CabinetAsset(**params)
    return asset, {**params, "handle_type": htype, "front": fkind, "layout": layout, "radius": radius}


def _make_low_flap_cabinet(rng, mesh_dir):
    """A low floor cabinet whose drop-down flap (hinged at its bottom edge, 2-5 cm above the floor over a
    kick plate) is its lowest compartment: one flap, two flaps side by side, or a flap under an open shelf.
    The flap's handle runs along its top edge, 0.3-0.45 m above the floor, standing well off the flap (the
    expert reaches handles this low and far with its approach pitched steeply down, and its lower finger
    needs the room behind the bar). Nothing with a handle sits right above the flap: a drawer there blocks
    that approach."""
    from scene_synthesizer import procedural_assets as pa

    layout = int(rng.integers(0, 3))
    kick = _u(rng, 0.02, 0.05)
    flap = _u(rng, 0.36, 0.46)
    if layout == 0:  # one flap
        W, upper, mask, types = _u(rng, 0.4, 0.56), 0.0, [[0], [1]], ["door_top", "closed"]
    elif layout == 1:  # two flaps side by side
        W, upper, mask, types = _u(rng, 0.6, 0.8), 0.0, [[0, 1], [2, 2]], ["door_top", "door_top", "closed"]
    else:  # an open shelf over the flap
        W, upper = _u(rng, 0.4, 0.56), _u(rng, 0.16, 0.24)
        mask, types = [[0], [1], [2]], ["open", "door_top", "closed"]
    heights = ([upper] if upper else []) + [flap, kick]
    H = float(sum(heights))
    front, fkind = _front_thickness(rng)
    shape, htype = _handle_shape(rng, mesh_dir)
    params = dict(
        width=W, depth=_u(rng, 0.32, 0.4), height=H, compartment_mask=mask, compartment_types=types,
        compartment_heights=heights, handle_width=_u(rng, 0.12, 0.2), handle_height=_u(rng, 0.06, 0.075),
        handle_depth=_u(rng, 0.016, 0.022), handle_offset=(0.0, _u(rng, 0.03, 0.05)), handle_shape_args=shape,
        frontboard_thickness=front,
    )
    asset = pa.CabinetAsset(**params)  # "door_top": opens at its top edge (hinge along the bottom)
    return asset, {**params, "handle_type": htype, "front": fkind, "layout": layout}


def _make_tilt_front_cabinet(rng, mesh_dir):
    """A floor cabinet of tall tilt-out fronts (a hamper or bin cabinet): each front is hinged along its
    bottom edge, 2-6 cm above the floor over a kick plate, and is 0.52-0.66 m tall under a closed top rail,
    so its handle (along the top edge) sits 0.44-0.6 m from the hinge, where the low flaps' sit 0.3-0.42 m
    and the catalog's bottom-hinged flaps hang 0.1-0.5 m up. One front, two side by side, or a front beside
    an open column (either side). Handles stand well off the front, as on the low flaps (the lower finger
    needs the room behind the bar when the arm reaches down to it)."""
    from scene_synthesizer import procedural_assets as pa

    layout = int(rng.integers(0, 3))
    kick = _u(rng, 0.01, 0.04)
    front_h = _u(rng, 0.52, 0.66)
    rail = _u(rng, 0.03, 0.07)
    if layout == 0:  # one front
        W, mask, types = _u(rng, 0.4, 0.56), [[0], [1], [2]], ["closed", "door_top", "closed"]
    elif layout == 1:  # two fronts side by side
        W, mask, types = _u(rng, 0.7, 0.9), [[0, 0], [1, 2], [3, 3]], ["closed", "door_top", "door_top", "closed"]
    else:  # a front beside an open column
        W, mask = _u(rng, 0.7, 0.9), [[0, 0], [1, 2], [3, 3]]
        types = ["closed", "door_top", "open", "closed"] if rng.random() < 0.5 else ["closed", "open", "door_top", "closed"]
    heights = [rail, front_h, kick]
    front, fkind = _front_thickness(rng)
    shape, htype = _handle_shape(rng, mesh_dir)
    params = dict(
        width=W, depth=_u(rng, 0.34, 0.44), height=float(sum(heights)), compartment_mask=mask,
        compartment_types=types, compartment_heights=heights, handle_width=_u(rng, 0.12, 0.22),
        handle_height=_u(rng, 0.06, 0.075), handle_depth=_u(rng, 0.016, 0.022),
        handle_offset=(0.0, _u(rng, 0.03, 0.05)), handle_shape_args=shape, frontboard_thickness=front,
    )
    asset = pa.CabinetAsset(**params)  # "door_top": opens at its top edge (hinge along the bottom)
    return asset, {**params, "handle_type": htype, "front": fkind, "layout": layout}


def _make_tight_bar_front_cabinet(rng, mesh_dir):
    """A floor cabinet with one tall drop-down front (0.45-0.62 m, hinged along its bottom edge 2-8 cm above the
    floor, under a closed top rail) whose bar stands close to the front: 3-4 cm free behind it, where the low
    flaps and tilt-out fronts leave 5-6 cm. A training generator (``TaskSpec.handle_train``): no other
    training generator holds a drop-down door by a bar that close, and a gripper reaching down to one must
    come in flatter (docs/results/floor-slip/)."""
    from scene_synthesizer import procedural_assets as pa

    kick = _u(rng, 0.02, 0.08)
    front_h = _u(rng, 0.45, 0.62)
    rail = _u(rng, 0.03, 0.12)
    heights = [rail, front_h, kick]
    depth = _u(rng, 0.011, 0.015)  # the bar's own depth; its standoff leaves 0.03-0.04 m behind it
    shape, htype = _handle_shape(rng, mesh_dir)
    params = dict(
        width=_u(rng, 0.45, 0.6), depth=_u(rng, 0.4, 0.5), height=float(sum(heights)), compartment_mask=[[0], [1], [2]],
        compartment_types=["closed", "door_top", "closed"], compartment_heights=heights,
        handle_width=_u(rng, 0.12, 0.2), handle_height=depth + _u(rng, 0.03, 0.04), handle_depth=depth,
        handle_offset=(0.0, _u(rng, 0.03, 0.05)), handle_shape_args=shape, frontboard_thickness=_u(rng, 0.015, 0.025),
    )
    asset = pa.CabinetAsset(**params)  # "door_top": opens at its top edge (hinge along the bottom)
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
        Category("bar_door_cabinet", ("door",), "cabinet with side-hinged doors opened by horizontal bars",
                 _make_bar_door_cabinet, stand=(0.0, 0.25),
                 colors=((0.74, 0.62, 0.48, 1.0), (0.86, 0.86, 0.83, 1.0), (0.4, 0.46, 0.52, 1.0))),
        Category("tight_bar_front_cabinet", ("door",), "floor cabinet: one tall drop-down front, its bar 3-4 cm off "
                 "the front", _make_tight_bar_front_cabinet,
                 colors=((0.78, 0.79, 0.8, 1.0), (0.55, 0.42, 0.3, 1.0), (0.35, 0.4, 0.44, 1.0))),
        # object families (assets/families.py), never in a task split
        Category("mixed_cabinet", ("door", "drawer"), "sideboard: recursively partitioned front of doors, drawers "
                 "and open shelves", _make_mixed_cabinet,
                 colors=((0.66, 0.5, 0.34, 1.0), (0.82, 0.84, 0.8, 1.0), (0.3, 0.38, 0.45, 1.0))),
        Category("sink_cabinet", ("door",), "sink base: double doors under a countertop with a sink, false drawer front",
                 _make_sink_cabinet, colors=((0.93, 0.93, 0.9, 1.0), (0.42, 0.5, 0.42, 1.0), (0.6, 0.47, 0.35, 1.0))),
        Category("tall_cabinet", ("door",), "pantry: tall narrow side-hinged doors, long bars at reach height",
                 _make_tall_cabinet, colors=((0.86, 0.86, 0.84, 1.0), (0.5, 0.38, 0.28, 1.0))),
        Category("vertical_handle_dresser", ("drawer",), "dresser with vertical or off-centre drawer handles",
                 _make_vertical_handle_dresser, colors=((0.7, 0.55, 0.4, 1.0), (0.9, 0.9, 0.86, 1.0), (0.3, 0.3, 0.34, 1.0))),
        Category("wide_door_cabinet", ("door",), "cabinet with one wide side-hinged door (0.42-0.6 m hinge to handle)",
                 _make_wide_door_cabinet, colors=((0.8, 0.78, 0.72, 1.0), (0.45, 0.32, 0.25, 1.0))),
        Category("low_flap_cabinet", ("door",), "low cabinet with drop-down flaps near the floor", _make_low_flap_cabinet,
                 colors=((0.58, 0.44, 0.32, 1.0), (0.9, 0.89, 0.86, 1.0), (0.36, 0.42, 0.5, 1.0))),
        Category("tilt_front_cabinet", ("door",), "hamper cabinet: tall tilt-out fronts hinged at the floor (0.44-0.6 m "
                 "hinge to handle)", _make_tilt_front_cabinet,
                 colors=((0.84, 0.8, 0.7, 1.0), (0.48, 0.36, 0.26, 1.0), (0.42, 0.5, 0.56, 1.0))),
    ]
}


def categories() -> list[str]:
    return list(CATEGORIES)
