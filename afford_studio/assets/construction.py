"""Edits of a scene-synthesizer ``CabinetAsset`` model that its parameters cannot express.

``CabinetAsset`` centres every drawer handle horizontally on its front (its ``handle_offset`` is read by
doors only) and always mounts side-hinged doors' handles vertically; it has no countertop. The object
families of ``assets/generators.py`` need more, so they build the cabinet with its own constructor and
then edit its URDF model (``yourdfpy``) before it is exported:

* ``place_handles``: turn a part's handle about the front normal (vertical bars on drawers, horizontal
  bars on side-hinged doors) and move it across the front (off-centre handles);
* ``add_countertop``: replace the cabinet's top board with a countertop slab that overhangs the front and
  sides, optionally with a sink cut-out, a basin hanging into the top compartment and a faucet.

All edits are rigid moves of existing geometry or added boxes/cylinders on the corpus link, so the
catalog's post-processing and annotation (``urdf.py``, ``annotation.py``) read them like any other part.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def rebuild(asset) -> None:
    """Rebuild the asset's URDF object (scene graph, meshes) from its edited ``robot`` description, so the
    export sees the edits."""
    import yourdfpy

    asset._model = yourdfpy.URDF(
        robot=asset._model.robot, build_scene_graph=True, load_meshes=True, build_collision_scene_graph=True,
        load_collision_meshes=True, force_mesh=False, force_collision_mesh=False,
    )
    asset._configuration = np.zeros(len(asset._model.actuated_joint_names))


def _geometry_mesh(geometry):
    import trimesh

    if geometry.box is not None:
        return trimesh.creation.box(np.asarray(geometry.box.size, dtype=float))
    if geometry.mesh is not None:
        m = trimesh.load(Path(geometry.mesh.filename), force="mesh")
        if geometry.mesh.scale is not None:
            m.apply_scale(geometry.mesh.scale)
        return m
    if geometry.cylinder is not None:
        return trimesh.creation.cylinder(radius=geometry.cylinder.radius, height=geometry.cylinder.length)
    return None


def _bounds(visuals) -> np.ndarray:
    """(2, 3) bounds, in the link frame, of the given visuals."""
    pts = []
    for v in visuals:
        m = _geometry_mesh(v.geometry)
        if m is None:
            continue
        o = np.eye(4) if v.origin is None else np.asarray(v.origin)
        pts.append(m.vertices @ o[:3, :3].T + o[:3, 3])
    P = np.concatenate(pts)
    return np.stack([P.min(0), P.max(0)])


def _is_handle(name: str | None) -> bool:
    return "handle" in (name or "").lower()


def place_handles(asset, links: list[str], vertical: bool, shift: tuple[float, float] = (0.0, 0.0),
                  margin: float = 0.02) -> dict[str, dict]:
    """Re-place the handle of each link in ``links``: its long axis along z (``vertical``) or x, then moved
    across the front by ``shift`` = (sx, sz), fractions in [-1, 1] of the free room between the handle and
    the front's edges (``margin`` kept from them; +x = the object's right as seen from the front, +z up).
    Works on drawers and doors alike (the handle turns about the front normal through its own centre).
    Returns, per link, the new handle centre and extents in the link frame (for the generator's record)."""
    from scipy.spatial.transform import Rotation

    robot = asset._model.robot
    by_name = {l.name: l for l in robot.links}
    placed = {}
    for name in links:
        link = by_name[name]
        hv = [v for v in link.visuals if _is_handle(v.name)]
        hc = [c for c in link.collisions if _is_handle(c.name)]
        if not hv:
            continue
        hb = _bounds(hv)
        bb = _bounds([v for v in link.visuals if not _is_handle(v.name)])
        c = hb.mean(0)
        ext = hb[1] - hb[0]
        is_vertical = ext[2] > ext[0]
        M = np.eye(4)
        if is_vertical != bool(vertical):
            R = np.eye(4)
            R[:3, :3] = Rotation.from_rotvec([0.0, np.pi / 2, 0.0]).as_matrix()
            T0, T1 = np.eye(4), np.eye(4)
            T0[:3, 3], T1[:3, 3] = -c, c
            M = T1 @ R @ T0
            ext = ext[[2, 1, 0]]
        # free room on the front around the (turned) handle, centred on the front's middle
        mid = bb.mean(0)
        room = np.maximum(0.5 * (bb[1] - bb[0]) - 0.5 * ext - margin, 0.0)
        target = np.array([mid[0] + float(np.clip(shift[0], -1, 1)) * room[0], c[1],
                           mid[2] + float(np.clip(shift[1], -1, 1)) * room[2]])
        Tm = np.eye(4)
        Tm[:3, 3] = target - c
        M = Tm @ M
        for el in hv + hc:
            el.origin = M @ (np.eye(4) if el.origin is None else np.asarray(el.origin))
        placed[name] = {"center": target.tolist(), "extent": ext.tolist(), "vertical": bool(vertical)}
    rebuild(asset)
    return placed


def _add_box(link, name: str, size, xyz) -> None:
    import yourdfpy

    T = np.eye(4)
    T[:3, 3] = xyz
    g = yourdfpy.Geometry(box=yourdfpy.Box(size=np.asarray(size, dtype=float)))
    link.visuals.append(yourdfpy.Visual(name=name, origin=T.copy(), geometry=g))
    link.collisions.append(yourdfpy.Collision(name=name, origin=T.copy(),
                                              geometry=yourdfpy.Geometry(box=yourdfpy.Box(size=np.asarray(size, dtype=float)))))


def _add_cylinder(link, name: str, radius: float, length: float, T: np.ndarray) -> None:
    import yourdfpy

    link.visuals.append(yourdfpy.Visual(name=name, origin=T.copy(),
                                        geometry=yourdfpy.Geometry(cylinder=yourdfpy.Cylinder(radius=radius, length=length))))
    link.collisions.append(yourdfpy.Collision(name=name, origin=T.copy(),
                                              geometry=yourdfpy.Geometry(cylinder=yourdfpy.Cylinder(radius=radius, length=length))))


def _slab(link, prefix: str, x_half: float, y0: float, y1: float, z: float, thickness: float,
          hole: tuple[float, float, float] | None) -> None:
    """A slab over x in [-x_half, x_half], y in [y0, y1], centred at height z; with ``hole`` = (width,
    y centre, front-to-back) as four pieces around a rectangular cut-out."""
    if hole is None:
        _add_box(link, prefix, (2 * x_half, y1 - y0, thickness), (0.0, 0.5 * (y0 + y1), z))
        return
    sw, cy, sd = hole
    hy0, hy1 = cy - sd / 2, cy + sd / 2
    _add_box(link, f"{prefix}_front", (2 * x_half, hy0 - y0, thickness), (0.0, 0.5 * (y0 + hy0), z))
    _add_box(link, f"{prefix}_back", (2 * x_half, y1 - hy1, thickness), (0.0, 0.5 * (hy1 + y1), z))
    side = x_half - sw / 2
    for s, nm in ((-1, "left"), (1, "right")):
        _add_box(link, f"{prefix}_{nm}", (side, sd, thickness), (s * (sw / 2 + side / 2), cy, z))


def add_countertop(asset, width: float, depth: float, height: float, thickness: float, overhang_front: float,
                   overhang_side: float, front_thickness: float, sink: tuple[float, float, float] | None = None,
                   wall: float = 0.008) -> dict:
    """Put a countertop slab ``thickness`` thick on a cabinet of ``width`` x ``depth`` x ``height`` (object
    frame: front = -y, centred in x and y, base at z = 0), reaching ``overhang_front`` past the front and
    ``overhang_side`` past each side; it rests on the cabinet's top board, so it clears the tops of the
    doors (``CabinetAsset``'s fronts reach the top board's underside). ``sink`` = (width, front-to-back,
    basin depth from the slab's top) cuts a hole in the slab (shrunk to fit between the fronts and a 5 cm
    strip at the back) and in the top board below (each as four pieces around
    it), hangs a basin of ``wall``-thick boards under it and puts a faucet behind it; the caller sizes the
    basin to stay inside the top compartment. Returns the countertop's geometry for the generator's record."""
    corpus = asset._model.robot.links[0]
    y0, y1 = -depth / 2 - overhang_front, depth / 2
    hole = None
    if sink is not None:
        # the basin stays 2 cm behind the fronts' inner face and leaves 5 cm at the back for the faucet
        lo, hi = -depth / 2 + front_thickness + 0.02, depth / 2 - 0.05
        sink = (min(sink[0], width - 0.1), min(sink[1], hi - lo), sink[2])
        cy = 0.5 * (lo + hi)
        hole = (sink[0], cy, sink[1])
    _slab(corpus, "countertop", width / 2 + overhang_side, y0, y1, height + thickness / 2, thickness, hole)
    out = {"countertop": [width + 2 * overhang_side, y1 - y0, thickness]}
    if sink is None:
        rebuild(asset)
        return out
    # the top board (behind the fronts, 1 cm below the slab) gets the same cut-out
    corpus.visuals = [v for v in corpus.visuals if v.name != "top"]
    corpus.collisions = [c for c in corpus.collisions if c.name != "top"]
    _slab(corpus, "top", width / 2, -depth / 2 + front_thickness, depth / 2, height - 0.005, 0.01, hole)
    sw, sd, sh = sink
    top = height + thickness
    zb = top - sh
    _add_box(corpus, "basin_bottom", (sw, sd, wall), (0.0, cy, zb + wall / 2))
    for s, nm in ((-1, "front"), (1, "back")):
        _add_box(corpus, f"basin_{nm}", (sw, wall, sh), (0.0, cy + s * (sd / 2 - wall / 2), zb + sh / 2))
    for s, nm in ((-1, "left"), (1, "right")):
        _add_box(corpus, f"basin_{nm}", (wall, sd - 2 * wall, sh), (s * (sw / 2 - wall / 2), cy, zb + sh / 2))
    # faucet: a post behind the basin and a spout reaching over it
    fy = 0.5 * (cy + sd / 2 + y1)
    post_h = 0.12
    T = np.eye(4)
    T[:3, 3] = (0.0, fy, top + post_h / 2)
    _add_cylinder(corpus, "faucet_post", 0.012, post_h, T)
    spout = min(0.09, fy - cy)
    _add_box(corpus, "faucet_spout", (0.02, spout, 0.018), (0.0, fy - spout / 2, top + post_h - 0.009))
    rebuild(asset)
    return {**out, "sink": [sw, sd, sh]}
