"""URDF post-processing of scene-synthesizer exports, for physics.

* sane inertials (solid-box inertia of each link's geometry, mass clamped to 0.2-3 kg; scene-synthesizer
  writes mass 0.1 kg with inertia 1 kg m^2);
* curved mesh handles get their collision split into convex slices along the handle (SAPIEN would take
  the convex hull of the whole U-shaped handle and fill the gap the fingers need);
* per-category colours.

Also the URDF reading helpers the annotation uses (link poses, geometry as trimesh meshes).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from afford_studio.assets.generators import Category


def origin_matrix(el) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    if el is None:
        return T
    xyz = [float(v) for v in el.get("xyz", "0 0 0").split()]
    rpy = [float(v) for v in el.get("rpy", "0 0 0").split()]
    T[:3, :3] = Rotation.from_euler("xyz", rpy).as_matrix()
    T[:3, 3] = xyz
    return T


def geom_mesh(geom_el, urdf_dir: Path):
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


def link_world_transforms(root) -> dict[str, np.ndarray]:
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
            T[c] = T[p] @ origin_matrix(j.find("origin"))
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


def postprocess(urdf_path: Path, category: Category, rng: np.random.Generator) -> tuple[dict[str, np.ndarray], Any]:
    """Fix inertials, split curved handle collisions into convex slices, colour the object."""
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
            mesh = geom_mesh(col.find("geometry"), urdf_dir)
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
            m = geom_mesh(col.find("geometry"), urdf_dir)
            if m is None:
                continue
            m.apply_transform(origin_matrix(col.find("origin")))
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
    return link_world_transforms(root), root
