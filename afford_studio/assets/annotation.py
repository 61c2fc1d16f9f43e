"""Part annotations of a catalog object, read off its geometry, and the choice of the default part.

``PartAnnotation`` (one movable part with a handle) and ``AssetInstance`` (a generated object) are the
catalog's data model; ``annotate`` derives them from a post-processed URDF, in the object frame at the
closed configuration: joint name/type/axis/origin/limits, the handle's grip bar as an oriented box, the
contact point (the middle of the bar's outward face, on the handle mesh), the grasp frame (TCP target)
and the opening motion. Object frame: scene-synthesizer's, front = -y, z up, base on z = 0.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from afford_studio.assets.urdf import geom_mesh, origin_matrix

FRONT_NORMAL = np.array([0.0, -1.0, 0.0])  # scene-synthesizer objects face -y

# How far the expert opens a part (and the ground-truth trajectory spans); success thresholds are lower.
DOOR_OPEN_TARGET = np.deg2rad(45.0)
DROP_DOOR_OPEN_TARGET = np.deg2rad(42.0)  # doors hinged at the bottom (oven, dishwasher)
DRAWER_OPEN_TARGET = 0.21
MIN_CLEARANCE = 0.012  # m between the bar's back and the part's face: less and the fingers cannot close round it
REACH_HEIGHT = 0.45  # m (world, stand included): the handle height the Panda reaches most comfortably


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
        return self.path(0.0, self.open_target if amount is None else amount, n)

    def path(self, start: float, end: float, n: int = 8) -> np.ndarray:
        """(n, 3) path of the contact point while the part moves from opening ``start`` to ``end`` (object
        frame; ``end < start`` runs it closed)."""
        c = np.append(np.asarray(self.contact), 1.0)
        return np.stack([(self.motion(q) @ c)[:3] for q in np.linspace(start, end, n)])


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


def _link_meshes(link, urdf_dir: Path, T: np.ndarray) -> tuple[list, list]:
    """The visual meshes of a URDF ``link`` placed by ``T`` (its pose in the object frame), split into the
    handle's (visuals named "...handle...") and the rest (the boards)."""
    handle_meshes, board_meshes = [], []
    for vis in link.findall("visual"):
        m = geom_mesh(vis.find("geometry"), urdf_dir)
        if m is None:
            continue
        m.apply_transform(T @ origin_matrix(vis.find("origin")))
        (handle_meshes if "handle" in (vis.get("name") or "").lower() else board_meshes).append(m)
    return handle_meshes, board_meshes


def _object_bounds(links: dict, urdf_dir: Path, link_T: dict[str, np.ndarray]):
    """The object-frame AABB of every visual mesh, as [[x0, y0, z0], [x1, y1, z1]]."""
    import trimesh

    all_meshes = []
    for link in links.values():
        for vis in link.findall("visual"):
            m = geom_mesh(vis.find("geometry"), urdf_dir)
            if m is not None:
                m.apply_transform(link_T[link.get("name")] @ origin_matrix(vis.find("origin")))
                all_meshes.append(m)
    return trimesh.util.concatenate(all_meshes).bounds.tolist() if all_meshes else [[0, 0, 0], [0, 0, 0]]


def _grip_geometry(handle_meshes: list, board_meshes: list, n: np.ndarray):
    """The handle's grip bar read off its meshes (object frame): its box, long-axis index, contact point, grip
    centre and the clearance behind it to the part's front face."""
    import trimesh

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
    return box, long_i, contact, center, clearance


def annotate(urdf_path: Path, root, link_T: dict[str, np.ndarray], handle_types: str) -> tuple[dict[str, PartAnnotation], list]:
    """The parts (movable links with a handle) of a post-processed URDF (``root``: its parsed XML, ``link_T``:
    each link's pose in the object frame at the closed configuration) and the object's bounds."""
    urdf_dir = urdf_path.parent
    links = {l.get("name"): l for l in root.findall("link")}
    parts: dict[str, PartAnnotation] = {}
    bounds = _object_bounds(links, urdf_dir, link_T)
    n = FRONT_NORMAL
    for j in root.findall("joint"):
        jtype = j.get("type")
        if jtype not in ("revolute", "prismatic"):
            continue
        child = j.find("child").get("link")
        handle_meshes, board_meshes = _link_meshes(links[child], urdf_dir, link_T[child])
        if not handle_meshes or not board_meshes:
            continue  # baskets and other handle-less parts are not manipulation targets
        box, long_i, contact, center, clearance = _grip_geometry(handle_meshes, board_meshes, n)
        axis = np.array([float(v) for v in (j.find("axis").get("xyz") if j.find("axis") is not None else "1 0 0").split()])
        Tj = link_T[j.find("parent").get("link")] @ origin_matrix(j.find("origin"))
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


def choose_default_part(parts: dict[str, PartAnnotation], kinds: tuple[str, ...], stand: float) -> str | None:
    """The most reachable handle of the first of ``kinds`` that has one: a grasp centre near
    ``REACH_HEIGHT`` above the floor (``stand`` = the height of the box the object stands on) and near the
    object's middle; parts with less than ``MIN_CLEARANCE`` behind the bar are not graspable. None if no
    part qualifies."""
    for kind in kinds:
        cands = [p for p in parts.values() if p.kind == kind and p.clearance >= MIN_CLEARANCE]
        if cands:
            return min(cands, key=lambda p: abs(p.grasp_center[2] + stand - REACH_HEIGHT) + 0.3 * abs(p.grasp_center[0])).name
    return None
