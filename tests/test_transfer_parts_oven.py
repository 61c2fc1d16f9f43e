"""The part description of an oven-like front, on a ray-cast RGB-D frame (no renderer): a drop-down door
(handle at its top edge, an inset window below the handle) between a control panel above and a storage
drawer below. The seams between the parts are thin lines on the image and 2 mm dips in depth, too shallow
for the plane walk; the window is a 6 mm recess whose edge is a line too. The description must read the
door as a door hinged at the bottom, taller than the drawer, and the drawer as a drawer, so a drawer source
matches the drawer. Before the walks stopped at image edges (``grad_thresh=inf`` below, the old behaviour)
the door's walk ran into the control panel and its lower boundary fell between the handles, and the door
read as a drawer (the range ovens of the transfer bench)."""

from __future__ import annotations

import math

import numpy as np

from afford_studio.affordance.geometry import detect_handles
from afford_studio.affordance.parts import describe_parts, description_similarity
from afford_studio.perception.rgbd import RGBDScene

H, W, F = 480, 640, 500.0
CAM = np.array([-1.0, 0.0, 0.5])
# OpenCV camera axes looking along +x, z up: x_cam = -y, y_cam = -z, z_cam = +x
R_CW = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
BODY, LINE, HANDLE = 81, 100, 190
Y0, Y1 = -0.25, 0.25  # the front's width (world y)
Z0, Z1 = 0.10, 0.80  # its height
DRAWER_TOP, DOOR_TOP = 0.26, 0.66  # the seams: drawer / door, door / control panel
WINDOW = (0.33, 0.612, -0.18, 0.18)  # z0, z1, y0, y1 of the door's window (its top edge under the handle)
HANDLES = {"drawer": 0.18, "door": 0.62}  # handle bar centre heights (world z)


def _boxes():
    """Handle bars as axis-aligned boxes (lo, hi) in front of the plane x = 0 (toward the camera)."""
    return {k: (np.array([-0.035, -0.15, z - 0.01]), np.array([-0.012, 0.15, z + 0.01])) for k, z in HANDLES.items()}


def oven_front() -> RGBDScene:
    v, u = np.mgrid[0:H, 0:W]
    rays_c = np.stack([(u - W / 2) / F, (v - H / 2) / F, np.ones_like(u, dtype=float)], axis=-1)  # (H, W, 3)
    d = rays_c @ R_CW.T  # world directions, the camera-z component 1 = depth per unit t
    depth = np.zeros((H, W))
    color = np.zeros((H, W), dtype=float)
    # the front plane x = 0 (recessed 6 mm in the window, 2 mm at the seams)
    t = (0.0 - CAM[0]) / d[..., 0]
    p = CAM + t[..., None] * d
    y, z = p[..., 1], p[..., 2]
    on = (y >= Y0) & (y <= Y1) & (z >= Z0) & (z <= Z1)
    win = (z >= WINDOW[0]) & (z <= WINDOW[1]) & (y >= WINDOW[2]) & (y <= WINDOW[3])
    seam = (np.abs(z - DRAWER_TOP) < 0.002) | (np.abs(z - DOOR_TOP) < 0.002)
    xs = np.where(win, 0.006, 0.0) + np.where(seam, 0.002, 0.0)
    t = (xs - CAM[0]) / d[..., 0]
    depth[on] = t[on]
    color[on] = BODY
    edge = win & ((np.abs(z - WINDOW[0]) < 0.002) | (np.abs(y - WINDOW[2]) < 0.002) | (np.abs(y - WINDOW[3]) < 0.002))
    color[on & (seam | edge)] = LINE
    # the handle bars (slab intersection, nearer than the front)
    for lo, hi in _boxes().values():
        with np.errstate(divide="ignore", invalid="ignore"):
            t0 = (lo - CAM) / d
            t1 = (hi - CAM) / d
        tn = np.nanmax(np.minimum(t0, t1), axis=-1)
        tf = np.nanmin(np.maximum(t0, t1), axis=-1)
        hit = (tn <= tf) & (tn > 0) & ((depth == 0) | (tn < depth))
        depth[hit] = tn[hit]
        color[hit] = HANDLE
    cam_to_world = np.eye(4)
    cam_to_world[:3, :3], cam_to_world[:3, 3] = R_CW, CAM
    K = np.array([[F, 0, W / 2], [0, F, H / 2], [0, 0, 1.0]])
    rgb = np.repeat(color[..., None], 3, axis=-1).astype(np.uint8)
    return RGBDScene(color=rgb, depth=depth.astype(np.float32), K=K, cam_to_world=cam_to_world,
                     mask=(depth > 0).astype(np.uint8))


def _describe(sc: RGBDScene, **kw):
    mask = sc.mask.astype(bool)
    pts = sc.point_cloud(mask)
    handles = detect_handles(pts, sc.cam_to_world[:3, 3])
    descs = describe_parts(sc, mask, handles, pts, **kw)
    by = {}
    for dsc in descs:
        name = min(HANDLES, key=lambda k: abs(HANDLES[k] - dsc.world[2]))
        assert abs(HANDLES[name] - dsc.world[2]) < 0.02, dsc.to_dict()
        by[name] = dsc
    assert set(by) == set(HANDLES), [x.to_dict() for x in descs]
    return by


def test_oven_front_door_and_drawer_described():
    by = _describe(oven_front())
    door, drawer = by["door"], by["drawer"]
    assert door.kind == "door" and door.hinge == "bottom", door.to_dict()
    assert drawer.kind == "drawer" and drawer.hinge == "", drawer.to_dict()
    # the drawer front: 0.16 m tall (Z0 .. the seam), the handle centred on it; the full 0.5 m width
    assert abs(drawer.size[1] - (DRAWER_TOP - Z0)) < 0.02, drawer.to_dict()
    assert abs(drawer.size[0] - (Y1 - Y0)) < 0.03, drawer.to_dict()
    # the door: from the control-panel seam down to the window's lower edge at least (the window edge is the
    # first line below the handle: a lower bound of the door's 0.40 m)
    top = DOOR_TOP - HANDLES["door"]
    assert door.size[1] > 0.25 and door.size[1] > 1.5 * drawer.size[1], door.to_dict()
    assert door.asym[1] > 0.6, door.to_dict()  # the handle at the panel's top edge
    assert abs(door.size[1] * (1 - door.asym[1]) / 2 - top) < 0.015, door.to_dict()  # handle -> top seam
    # a drawer source (a centred handle on a 0.5 x 0.18 m front) matches the drawer, not the door
    src = drawer.__class__(handle=drawer.handle, kind="drawer", pos=np.array([0.5, 0.6]), rank=np.array([0.5, 0.5]),
                           size=np.array([0.5, 0.18]), hinge="", world=drawer.world, asym=np.zeros(2))
    assert description_similarity(drawer, src)[0] > description_similarity(door, src)[0] + 0.2


def test_oven_front_old_walks_read_the_door_as_a_drawer():
    """The behaviour the image-edge stop fixed (walks stop only where the surface leaves the plane): the
    door's top walk crosses the control-panel seam and the door reads as a drawer-like panel."""
    by = _describe(oven_front(), grad_thresh=math.inf)
    assert by["door"].kind == "drawer", by["door"].to_dict()
    assert by["door"].size[1] * (1 - by["door"].asym[1]) / 2 > DOOR_TOP - HANDLES["door"] + 0.05
