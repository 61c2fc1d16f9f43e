"""The object catalog: articulated objects generated from (category, seed) with scene-synthesizer 1.15.

Every instance is a URDF written by ``scene_synthesizer`` (procedural cabinets, drawers, microwave,
refrigerator, range/oven, dishwasher, wall cabinet, kitchen island), with sizes and handle shapes sampled
from ``numpy.random.default_rng(seed)`` and scaled to a *toy kitchen* the Panda can reach (a 0.8-1 m
refrigerator, a 0.6-0.75 m range, ...). The exported URDF is post-processed for physics:

* sane inertials (solid-box inertia of each link's geometry, mass clamped to 0.2-3 kg; scene-synthesizer
  writes mass 0.1 kg with inertia 1 kg m^2);
* curved mesh handles get their collision split into convex slices along the handle (SAPIEN would take
  the convex hull of the whole U-shaped handle and fill the gap the fingers need);
* per-category colours.

Annotations (``PartAnnotation``) come from the geometry itself, in the object frame at the closed
configuration: joint name/type/axis/origin/limits, the handle's grip bar as an oriented box, the
contact point (the middle of the bar's outward face, on the handle mesh), the grasp frame (TCP target)
and the opening motion. Object frame: scene-synthesizer's, front = -y, z up, base on z = 0.

Generated files are cached under ``$AFFORD_STUDIO_CACHE`` (default ``~/.cache/afford-studio``)
``/assets/<category>/<seed>-v<CATALOG_VERSION>/`` and written atomically (temp folder + rename), so
concurrent workers and interrupted builds never see half-written instances.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable

import numpy as np

from afford_studio.io import to_jsonable

CATALOG_VERSION = 8  # cache folder version: bump on any change of files or annotations
GEOMETRY_STREAM = 6  # random stream of the shape parameters: bump only to re-draw every instance
FRONT_NORMAL = np.array([0.0, -1.0, 0.0])  # scene-synthesizer objects face -y

# How far the expert opens a part (and the ground-truth trajectory spans); success thresholds are lower.
DOOR_OPEN_TARGET = np.deg2rad(45.0)
DROP_DOOR_OPEN_TARGET = np.deg2rad(42.0)  # doors hinged at the bottom (oven, dishwasher)
DRAWER_OPEN_TARGET = 0.21


def cache_root() -> Path:
    return Path(os.environ.get("AFFORD_STUDIO_CACHE", Path.home() / ".cache" / "afford-studio"))


# ----------------------------------------------------------------------------- annotations
@dataclass
class HandleBox:
    """Oriented box of the handle's grip bar: ``center`` (3,), ``rotation`` (3, 3) columns = (long axis,
    cross axis, outward normal), ``size`` (3,) extents along those columns."""

    center: list[float]
    rotation: list[list[float]]
    size: list[float]

    def corners(self) -> np.ndarray:
        c, R, s = np.asarray(self.center), np.asarray(self.rotation), np.asarray(self.size)
        signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], dtype=float)
        return c + (signs * s / 2) @ R.T

    def contains(self, p: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Whether points (..., 3) in the box's frame lie inside the box grown by ``margin``."""
        local = (np.asarray(p) - np.asarray(self.center)) @ np.asarray(self.rotation)
        return np.all(np.abs(local) <= np.asarray(self.size) / 2 + margin, axis=-1)


@dataclass
class PartAnnotation:
    """One movable part with a handle; all geometry in the object frame at the closed configuration."""

    name: str  # part name (the link name without the "obj_" prefix), e.g. "door_0_0", "drawer_0_1"
    kind: str  # "door" (revolute) or "drawer" (prismatic)
    link: str  # SAPIEN/URDF link name
    joint: str
    joint_type: str  # "revolute" | "prismatic"
    axis: list[float]  # unit joint axis (object frame); opening = positive joint motion
    origin: list[float]  # a point on the joint axis (object frame)
    lower: float
    upper: float
    handle: HandleBox
    handle_orientation: str  # "vertical" | "horizontal" (long axis of the grip bar)
    handle_type: str  # "box_bar" | "curved_bar"
    contact: list[float]  # ground-truth contact point on the handle's outward face
    grasp_center: list[float]  # middle of the grip bar (the TCP target of a grasp)
    clearance: float  # free space between the bar's back and the part's front face (m)
    open_target: float  # joint displacement the expert pulls to (rad or m)

    def motion(self, q: float) -> np.ndarray:
        """4x4 transform (object frame) that moves the part from closed to joint displacement ``q``."""
        T = np.eye(4)
        axis = np.asarray(self.axis)
        if self.joint_type == "prismatic":
            T[:3, 3] = axis * q
            return T
        from scipy.spatial.transform import Rotation

        R = Rotation.from_rotvec(axis * q).as_matrix()
        o = np.asarray(self.origin)
        T[:3, :3] = R
        T[:3, 3] = o - R @ o
        return T

    def trajectory(self, n: int = 8, amount: float | None = None) -> np.ndarray:
        """(n, 3) ground-truth post-contact path of the contact point while opening (object frame)."""
        amount = self.open_target if amount is None else amount
        c = np.append(np.asarray(self.contact), 1.0)
        return np.stack([(self.motion(q) @ c)[:3] for q in np.linspace(0.0, amount, n)])


@dataclass
class AssetInstance:
    """A generated object: its URDF on disk plus part annotations and the parameters it was built from."""

    category: str
    seed: int
    urdf: str
    parts: dict[str, PartAnnotation]
    default_part: str
    bounds: list[list[float]]  # object-frame AABB at the closed configuration (2, 3)
    params: dict[str, Any] = field(default_factory=dict)
    stand_height: float = 0.0  # the object stands on a box this tall (microwave, wall cabinet)

    @property
    def name(self) -> str:
        return f"{self.category}-{self.seed}"

    def part(self, name: str | None = None) -> PartAnnotation:
        name = name or self.default_part
        if name not in self.parts:
            raise KeyError(f"{self.name} has no part {name!r}; parts: {sorted(self.parts)}")
        return self.parts[name]

    def to_json(self) -> dict:
        d = asdict(self)
        return d

    @staticmethod
    def from_json(d: dict) -> "AssetInstance":
        parts = {}
        for k, p in d["parts"].items():
            p = dict(p)
            p["handle"] = HandleBox(**p["handle"])
            parts[k] = PartAnnotation(**p)
        d = dict(d)
        d["parts"] = parts
        return AssetInstance(**d)


# ----------------------------------------------------------------------------- categories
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


# ----------------------------------------------------------------------------- URDF post-processing
def _origin_matrix(el) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    if el is None:
        return T
    xyz = [float(v) for v in el.get("xyz", "0 0 0").split()]
    rpy = [float(v) for v in el.get("rpy", "0 0 0").split()]
    T[:3, :3] = Rotation.from_euler("xyz", rpy).as_matrix()
    T[:3, 3] = xyz
    return T


def _geom_mesh(geom_el, urdf_dir: Path):
    import trimesh

    box = geom_el.find("box")
    if box is not None:
        return trimesh.creation.box([float(v) for v in box.get("size").split()])
    mesh = geom_el.find("mesh")
    if mesh is not None:
        m = trimesh.load(urdf_dir / mesh.get("filename"), force="mesh")
        if mesh.get("scale"):
            m.apply_scale([float(v) for v in mesh.get("scale").split()])
        return m
    cyl = geom_el.find("cylinder")
    if cyl is not None:
        return trimesh.creation.cylinder(radius=float(cyl.get("radius")), height=float(cyl.get("length")))
    sph = geom_el.find("sphere")
    if sph is not None:
        return trimesh.creation.icosphere(radius=float(sph.get("radius")))
    return None


def _link_world_transforms(root) -> dict[str, np.ndarray]:
    """Object-frame pose of every link at the zero configuration."""
    children = {}
    for j in root.findall("joint"):
        children.setdefault(j.find("parent").get("link"), []).append(j)
    child_links = {j.find("child").get("link") for j in root.findall("joint")}
    roots = [l.get("name") for l in root.findall("link") if l.get("name") not in child_links]
    T = {r: np.eye(4) for r in roots}
    stack = list(roots)
    while stack:
        p = stack.pop()
        for j in children.get(p, []):
            c = j.find("child").get("link")
            T[c] = T[p] @ _origin_matrix(j.find("origin"))
            stack.append(c)
    return T


def _slice_convex(mesh, axis: np.ndarray, n: int):
    """Split a mesh into ``n`` slabs along ``axis`` and return the convex hull of each (for collision)."""
    import trimesh

    proj = mesh.vertices @ axis
    lo, hi = proj.min(), proj.max()
    edges = np.linspace(lo, hi, n + 1)
    pieces = []
    for a, b in zip(edges[:-1], edges[1:]):
        try:
            m = trimesh.intersections.slice_mesh_plane(mesh, axis, axis * a, cap=True)
            m = trimesh.intersections.slice_mesh_plane(m, -axis, axis * b, cap=True)
        except Exception:
            continue
        if m is None or len(m.vertices) < 4:
            continue
        try:
            h = m.convex_hull
        except Exception:
            continue
        if h.volume > 1e-9:
            pieces.append(h)
    return pieces


def _postprocess(urdf_path: Path, category: Category, rng: np.random.Generator) -> tuple[dict[str, np.ndarray], Any]:
    """Fix inertials, split curved handle collisions into convex slices, colour the object."""
    import trimesh

    tree = ET.parse(urdf_path)
    root = tree.getroot()
    urdf_dir = urdf_path.parent
    body = category.colors[int(rng.integers(0, len(category.colors)))]
    accent = (0.15, 0.15, 0.15, 1.0) if np.mean(body[:3]) > 0.5 else (0.85, 0.85, 0.85, 1.0)
    handle_rgba = (0.72, 0.72, 0.75, 1.0) if rng.random() < 0.5 else accent
    for link in root.findall("link"):
        # ---- colours
        for vis in link.findall("visual"):
            name = (vis.get("name") or "").lower()
            mat = vis.find("material")
            if mat is None:
                mat = ET.SubElement(vis, "material", {"name": (vis.get("name") or "m") + "_mat"})
            col = mat.find("color")
            if col is None:
                col = ET.SubElement(mat, "color")
            rgba = handle_rgba if "handle" in name else body
            if any(k in name for k in ("plate", "stove", "display", "panel_display", "control")):
                rgba = (0.1, 0.1, 0.1, 1.0)
            col.set("rgba", " ".join(f"{v:.3f}" for v in rgba))
        # ---- curved handle collisions -> convex slices
        for col in list(link.findall("collision")):
            name = (col.get("name") or "").lower()
            mesh_el = col.find("geometry/mesh")
            if "handle" not in name or mesh_el is None:
                continue
            mesh = _geom_mesh(col.find("geometry"), urdf_dir)
            if mesh is None:
                continue
            ext = mesh.extents
            axis = np.eye(3)[int(np.argmax(ext))]
            pieces = _slice_convex(mesh, axis, 12)
            if not pieces:
                continue
            link.remove(col)
            for k, piece in enumerate(pieces):
                fn = f"{Path(mesh_el.get('filename')).stem}_col{k}.obj"
                piece.export(urdf_dir / fn)
                new = ET.SubElement(link, "collision", {"name": f"{col.get('name')}_col{k}"})
                o = col.find("origin")
                if o is not None:
                    ET.SubElement(new, "origin", dict(o.attrib))
                g = ET.SubElement(new, "geometry")
                ET.SubElement(g, "mesh", {"filename": fn})
        # ---- inertials from collision geometry
        lo, hi, vol, centers = np.full(3, np.inf), np.full(3, -np.inf), 0.0, []
        for col in link.findall("collision"):
            m = _geom_mesh(col.find("geometry"), urdf_dir)
            if m is None:
                continue
            m.apply_transform(_origin_matrix(col.find("origin")))
            b = m.bounds
            lo, hi = np.minimum(lo, b[0]), np.maximum(hi, b[1])
            v = float(np.prod(m.extents))
            vol += v
            centers.append((v, m.bounds.mean(axis=0)))
        inertial = link.find("inertial")
        if inertial is not None:
            link.remove(inertial)
        if not centers:
            continue
        mass = float(np.clip(vol * 250.0, 0.2, 3.0))
        com = sum(v * c for v, c in centers) / max(vol, 1e-12)
        d = np.maximum(hi - lo, 0.01)
        I = mass / 12.0 * np.array([d[1] ** 2 + d[2] ** 2, d[0] ** 2 + d[2] ** 2, d[0] ** 2 + d[1] ** 2])
        inertial = ET.Element("inertial")
        ET.SubElement(inertial, "origin", {"xyz": " ".join(f"{v:.6f}" for v in com), "rpy": "0 0 0"})
        ET.SubElement(inertial, "mass", {"value": f"{mass:.6f}"})
        ET.SubElement(inertial, "inertia", {"ixx": f"{I[0]:.6g}", "ixy": "0", "ixz": "0", "iyy": f"{I[1]:.6g}",
                                            "iyz": "0", "izz": f"{I[2]:.6g}"})
        link.insert(0, inertial)
    tree.write(urdf_path, xml_declaration=True, encoding="utf-8")
    return _link_world_transforms(root), root


# ----------------------------------------------------------------------------- annotation
def _annotate(urdf_path: Path, root, link_T: dict[str, np.ndarray], handle_types: str) -> tuple[dict[str, PartAnnotation], list]:
    import trimesh

    urdf_dir = urdf_path.parent
    links = {l.get("name"): l for l in root.findall("link")}
    parts: dict[str, PartAnnotation] = {}
    all_meshes = []
    for link in links.values():
        for vis in link.findall("visual"):
            m = _geom_mesh(vis.find("geometry"), urdf_dir)
            if m is not None:
                m.apply_transform(link_T[link.get("name")] @ _origin_matrix(vis.find("origin")))
                all_meshes.append(m)
    bounds = trimesh.util.concatenate(all_meshes).bounds.tolist() if all_meshes else [[0, 0, 0], [0, 0, 0]]
    n = FRONT_NORMAL
    for j in root.findall("joint"):
        jtype = j.get("type")
        if jtype not in ("revolute", "prismatic"):
            continue
        child = j.find("child").get("link")
        link = links[child]
        Tl = link_T[child]
        handle_meshes, board_meshes = [], []
        for vis in link.findall("visual"):
            m = _geom_mesh(vis.find("geometry"), urdf_dir)
            if m is None:
                continue
            m.apply_transform(Tl @ _origin_matrix(vis.find("origin")))
            (handle_meshes if "handle" in (vis.get("name") or "").lower() else board_meshes).append(m)
        if not handle_meshes or not board_meshes:
            continue  # baskets and other handle-less parts are not manipulation targets
        hm = trimesh.util.concatenate(handle_meshes)
        # dense surface samples (box handles have vertices only at their corners)
        samples, _ = trimesh.sample.sample_surface(hm, 20000, seed=0)
        V = np.concatenate([hm.vertices, samples])
        # long axis of the grip: the larger extent among object x and z
        ext = V.max(0) - V.min(0)
        long_i = 0 if ext[0] >= ext[2] else 2
        a = np.eye(3)[long_i]
        b = np.cross(n, a)
        R = np.stack([a, b, n], axis=1)
        L = V @ R  # handle vertices in (long, cross, normal) coordinates
        mid = 0.5 * (L[:, 0].min() + L[:, 0].max())
        half = 0.5 * (L[:, 0].max() - L[:, 0].min())
        sel = np.abs(L[:, 0] - mid) < 0.2 * half
        if sel.sum() < 4:
            sel = np.abs(L[:, 0] - mid) < 0.5 * half
        front = L[sel, 2].max()
        back = L[sel, 2].min()
        thick_n = front - back
        cross_c = 0.5 * (L[sel, 1].min() + L[sel, 1].max())
        thick_b = L[sel, 1].max() - L[sel, 1].min()
        # grip length: the part of the handle whose outer surface is within 3 mm of the bar's front
        bar = L[:, 2] >= front - 0.003
        grip_lo, grip_hi = L[bar, 0].min(), L[bar, 0].max()
        grip_mid = 0.5 * (grip_lo + grip_hi)
        center_l = np.array([grip_mid, cross_c, 0.5 * (front + back)])
        center = R @ center_l
        box = HandleBox(center=center.tolist(), rotation=R.tolist(), size=[float(grip_hi - grip_lo), float(thick_b), float(thick_n)])
        # contact: closest point of the handle mesh to a point in front of the bar's middle
        probe = R @ np.array([grip_mid, cross_c, front + 0.05])
        cp, _, _ = trimesh.proximity.closest_point(hm, probe[None])
        contact = cp[0]
        # the part's front face (boards only) behind the handle, for clearance
        BV = np.concatenate([m.vertices for m in board_meshes]) @ R
        near = (np.abs(BV[:, 0] - grip_mid) < half) & (np.abs(BV[:, 1] - cross_c) < 0.05)
        face = BV[near, 2].max() if near.any() else BV[:, 2].max()
        clearance = float(back - face)
        axis = np.array([float(v) for v in (j.find("axis").get("xyz") if j.find("axis") is not None else "1 0 0").split()])
        Tj = link_T[j.find("parent").get("link")] @ _origin_matrix(j.find("origin"))
        axis_obj = Tj[:3, :3] @ axis
        axis_obj /= np.linalg.norm(axis_obj)
        lim = j.find("limit")
        lower, upper = float(lim.get("lower", 0)), float(lim.get("upper", 0))
        kind = "door" if jtype == "revolute" else "drawer"
        horizontal_hinge = kind == "door" and abs(axis_obj[2]) < 0.5
        target = (DROP_DOOR_OPEN_TARGET if horizontal_hinge else DOOR_OPEN_TARGET) if kind == "door" else DRAWER_OPEN_TARGET
        target = float(min(target, upper - 1e-3))
        part_name = child[4:] if child.startswith("obj_") else child
        parts[part_name] = PartAnnotation(
            name=part_name, kind=kind, link=child, joint=j.get("name"), joint_type=jtype,
            axis=axis_obj.tolist(), origin=Tj[:3, 3].tolist(), lower=lower, upper=upper, handle=box,
            handle_orientation="horizontal" if long_i == 0 else "vertical", handle_type=handle_types,
            contact=contact.tolist(), grasp_center=center.tolist(), clearance=clearance, open_target=target,
        )
        # opening must move the handle outward (toward -y); flip the sign convention check
        moved = parts[part_name].trajectory(2, amount=min(0.05, target))[1] - contact
        if moved @ n < 0:
            raise RuntimeError(f"{urdf_path}: joint {j.get('name')} opens inward; unsupported")
    return parts, bounds


# ----------------------------------------------------------------------------- reachability
HANDLE_Z_RANGE = (0.2, 0.8)


def _choose_default(parts: dict[str, PartAnnotation], kinds: tuple[str, ...], stand: float) -> str | None:
    """The most reachable handle of the category's first target kind (handle height near 0.45 m)."""
    for kind in kinds:
        cands = [p for p in parts.values() if p.kind == kind and p.clearance >= 0.012]
        if cands:
            return min(cands, key=lambda p: abs(p.grasp_center[2] + stand - 0.45) + 0.3 * abs(p.grasp_center[0])).name
    return None


# ----------------------------------------------------------------------------- build + cache
def _instance_dir(category: str, seed: int) -> Path:
    return cache_root() / "assets" / category / f"{seed}-v{CATALOG_VERSION}"


def _build(category: str, seed: int, out: Path) -> AssetInstance:
    import scene_synthesizer as synth

    cat = CATEGORIES[category]
    rng = np.random.default_rng([GEOMETRY_STREAM, _stable_hash(category), seed])
    mesh_tmp = tempfile.mkdtemp(prefix="ss-mesh-")
    try:
        asset, params = cat.make(rng, mesh_tmp)
        scene = synth.Scene()
        scene.add_object(asset, "obj")
        urdf = out / "object.urdf"
        scene.export(str(urdf))
    finally:
        shutil.rmtree(mesh_tmp, ignore_errors=True)
    link_T, root = _postprocess(urdf, cat, rng)
    parts, bounds = _annotate(urdf, root, link_T, params.get("handle_type", "box_bar"))
    stand = _u(rng, *cat.stand) if cat.stand[1] > 0 else 0.0
    default = _choose_default(parts, cat.kinds, stand)
    if default is None:
        raise RuntimeError(f"{category} seed {seed}: no graspable {cat.kinds} part")
    params = {k: v for k, v in params.items() if k not in ("tmp_mesh_dir",)}
    if isinstance(params.get("handle_shape_args"), dict):
        params["handle_shape_args"] = {k: v for k, v in params["handle_shape_args"].items() if k != "tmp_mesh_dir"}
    inst = AssetInstance(category=category, seed=int(seed), urdf=str(urdf), parts=parts, default_part=default,
                         bounds=bounds, params=to_jsonable(params), stand_height=float(stand))
    return inst


def _stable_hash(s: str) -> int:
    import zlib

    return zlib.crc32(s.encode())


@lru_cache(maxsize=256)
def get_asset(category: str, seed: int) -> AssetInstance:
    """Build (or load from the cache) the instance ``(category, seed)``; any integer seed works."""
    if category not in CATEGORIES:
        raise KeyError(f"unknown category {category!r}; choose one of {sorted(CATEGORIES)}")
    seed = int(seed)
    final = _instance_dir(category, seed)
    meta = final / "instance.json"
    if meta.is_file():
        d = json.loads(meta.read_text())
        d["urdf"] = str(final / "object.urdf")
        return AssetInstance.from_json(d)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{seed}.", dir=final.parent))
    try:
        inst = _build(category, seed, tmp)
        d = inst.to_json()
        d["urdf"] = "object.urdf"
        (tmp / "instance.json").write_text(json.dumps(d, indent=1))
        os.chmod(tmp, 0o755)
        try:
            os.rename(tmp, final)
        except OSError:  # another process won the race: use theirs
            shutil.rmtree(tmp, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    d = json.loads(meta.read_text())
    d["urdf"] = str(final / "object.urdf")
    return AssetInstance.from_json(d)
