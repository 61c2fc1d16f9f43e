"""One source of truth for a tab's 3D view: every layer is a function of the tab's ``TabState``.

Panels change the state and call ``ctx.changed(layer, ...)``; ``SceneView.redraw`` removes a layer's nodes
and draws them again from the state (or leaves them off when the layer is hidden). So nothing stale
survives a scene change, a new transfer, an undo or a new rollout. Layers (all under ``/<key>``):

scene (cloud + camera; without the object's points while the object layer shows it), image (the camera image
with contact / part outline / projected trajectory drawn on it; a click on it sets the contact), robot, object
(the articulated object's URDF at a live or replayed rollout state, its joints moving), source (the entry the transfer used, in a half-size inset
away from the robot), parts, contact (a marker in a colour no other layer uses + a drag gizmo),
trajectory, samples (guided / unguided TCP paths, magenta rows where guidance acted), rollout.
"""

from __future__ import annotations

import html
import threading
import time
from dataclasses import dataclass

import numpy as np

from web_panels.draw import (ACTIVE_COLOR, ALIGNED_COLOR, CANDIDATE_COLOR, CONTACT_COLOR, GUIDED_COLOR, OBS_COLOR, ROLLOUT_COLOR, SOURCE_COLOR,
                             TARGET_COLOR, TRAJ_COLOR, UNGUIDED_COLOR, polyline_segments, rotation_wxyz, subsample)

INSET_SCALE = 0.5  # the source entry is drawn at half size
IMAGE_WIDTH_M = 0.44  # width of the camera-image plane in the 3D view


@dataclass(frozen=True)
class Layer:
    key: str
    label: str
    colors: tuple  # ((name, rgb), ...) for the legend


LAYERS = (
    Layer("scene", "Scene cloud + RGB-D camera", ()),
    Layer("image", "Camera image (click: set contact)", ()),
    Layer("robot", "Robot", ()),
    Layer("object", "Object at the rollout state (its joints move)", ()),
    Layer("source", "Source entry (inset)", (("source object / contact", SOURCE_COLOR),)),
    Layer("parts", "Part clouds", (("target part", TARGET_COLOR), ("source part, ICP-aligned (small points)", ALIGNED_COLOR))),
    Layer("contact", "Contact + drag gizmo", (("target contact", CONTACT_COLOR),
                                              ("other candidate part (ambiguous; click to use)", CANDIDATE_COLOR))),
    Layer("trajectory", "Transferred trajectory", (("trajectory", TRAJ_COLOR),)),
    Layer("samples", "Policy samples", (("guided (thin, on top)", GUIDED_COLOR), ("unguided (wide, under)", UNGUIDED_COLOR),
                                        ("rings: rows guidance acted on", ACTIVE_COLOR),
                                        ("policy's observation cloud", OBS_COLOR))),
    Layer("rollout", "Rollout TCP path", (("executed TCP", ROLLOUT_COLOR), ("chunk predictions", (120, 120, 120)))),
)


def legend_html() -> str:
    rows = []
    for layer in LAYERS:
        for name, c in layer.colors:
            rows.append(f'<span style="display:inline-block;width:11px;height:11px;border-radius:6px;margin-right:4px;'
                        f'background:rgb{tuple(c)}"></span>{html.escape(name)}')
    return '<div style="font-size:0.8em;line-height:1.5">' + "<br>".join(rows) + "</div>"


class _Ref:
    """An object's identity in a signature: equal only to a ``_Ref`` of the same object, and holding it, so
    no new object can take its ``id`` while the signature is kept."""

    __slots__ = ("obj",)

    def __init__(self, obj):
        self.obj = obj

    def __eq__(self, other) -> bool:
        return isinstance(other, _Ref) and other.obj is self.obj

    def __hash__(self) -> int:
        return id(self.obj)


class _LayerScene:
    """``client.scene`` for one layer's redraw: the ``add_*`` calls go through and their handles are kept, so
    the redraw can remove exactly the layer's nodes it did not draw again. A node drawn again under its name
    is replaced in place (viser's same-name replacement), never removed and re-created, so the browser never
    sees a remove and a create of one name race in its message buffer."""

    def __init__(self, scene, handles: dict):
        self._scene = scene
        self._handles = handles

    def __getattr__(self, attr):
        fn = getattr(self._scene, attr)
        if not attr.startswith("add_"):
            return fn

        def add(name, *args, **kwargs):
            h = fn(name, *args, **kwargs)
            self._handles[name] = h
            return h

        return add


# the order a sync visits the layers: the object before the scene cloud, which leaves out the object's own
# points exactly when the object layer drew the object
SYNC_ORDER = ("object", "scene", "image", "robot", "source", "parts", "contact", "trajectory", "samples", "rollout")


class SceneView:
    """Draws a tab's layers from its state; owns the robot model, the gizmo and the image plane pose.

    ``sync()`` is the one path every redraw takes: for each layer it computes a small signature of the
    state the layer shows (object identities, lengths, the step shown, visibility) and redraws the layers
    whose signature changed since they were drawn, so a repeated call with the same state sends nothing."""

    def __init__(self, ctx):
        self.ctx = ctx
        self.visible = {layer.key: True for layer in LAYERS}
        self.options = {"rings": True}  # sub-layer toggles: the rows guidance acted on, as rings
        self.robot = None
        self.gizmo = None
        self.on_gizmo = None  # callback(position) set by the contact panel
        self.on_image_click = None  # callback(u, v) set by the contact panel
        self.on_candidate = None  # callback(contact (3,)) set by the contact panel: a candidate marker clicked
        self.image_pose = None  # (center (3,), right (3,), up (3,), width_m, height_m, W, H)
        self.frame = None  # (inset anchor, image center, camera position, look-at) for the current scene
        self._frame_for = None  # the scene the frame was computed for
        self.messages = 0  # scene messages queued by redraws (bench)
        self.draw_s: dict[str, float] = {}  # layer -> seconds its last redraw took (bench)
        self.redraws: dict[str, int] = {}  # layer -> how many times it was redrawn (tests, bench)
        self._drawn: dict[str, object] = {}  # layer -> signature of the state it was last drawn from
        self._nodes: dict[str, dict] = {}  # layer -> {node name: handle} it drew
        self._s = None  # the _LayerScene of the layer being drawn
        self.object_model = None  # ViserUrdf of the rollout's object
        self._object_root = None  # frame handle of its build (``/object/b<n>``: a fresh name per build)
        self._object_builds = 0
        self._object_key = None  # (category, seed, pose) it was built for
        self.object_cfg = None  # (J,) joint values last applied to it, in its actuated-joint order
        self._scene_drops_object = False  # the scene cloud was last drawn without the object's points
        self.demo_active = False  # the Demos tab shows a demonstration instead of the tab's scene
        self.demo_q = None  # the demo's robot joints then
        self._draw_lock = threading.RLock()

    # ------------------------------------------------------------------ public
    def set_visible(self, key: str, on: bool) -> None:
        if key in self.visible:
            self.visible[key] = bool(on)
        else:
            self.options[key] = bool(on)
        self.sync()

    def redraw(self, *keys: str) -> None:
        """Kept for callers that name layers: every redraw is a ``sync()`` of all layers from the state."""
        self.sync()

    def sync(self) -> None:
        """Bring every layer in line with the tab's state. Jobs finish on their own threads, so syncs are
        serialized: two threads replacing the same scene nodes would touch each other's handles."""
        with self._draw_lock:
            scene = self.ctx.state.scene
            if scene is not self._frame_for or (scene is None) != (self.frame is None):
                self._compute_frame()
                self._frame_for = scene
            for k in SYNC_ORDER:
                sig = self._signature(k)
                if k in self._drawn and self._drawn[k] == sig:
                    continue
                t0 = time.perf_counter()
                old, new = self._nodes.get(k, {}), {}
                self._s = _LayerScene(self.ctx.client.scene, new)
                try:
                    getattr(self, f"_draw_{k}")()
                finally:
                    self._s = None
                    self._drop_stale(old, new)
                    self._nodes[k] = new
                self._drawn[k] = self._signature(k)  # after the draw: it may have changed what it depends on
                self.draw_s[k] = time.perf_counter() - t0
                self.redraws[k] = self.redraws.get(k, 0) + 1

    @staticmethod
    def _drop_stale(old: dict, new: dict) -> None:
        import warnings

        for name in sorted(set(old) - set(new), key=lambda n: n.count("/")):
            with warnings.catch_warnings():  # a child goes with its parent: removing it again only warns
                warnings.simplefilter("ignore")
                try:
                    old[name].remove()
                except Exception:
                    pass

    def _signature(self, k: str):
        """What layer ``k`` shows, as a small comparable value (identities and lengths, no array contents).
        Identities are held as ``_Ref``s, never as ``id()`` numbers, which a new object may reuse."""
        st = self.ctx.state
        on = self._on(k)
        if k == "robot" and self.demo_active:
            return on, "demo", _q_key(self.demo_q)
        if k == "scene":
            return on, _Ref(st.scene), self._object_drawn()
        if k == "image":
            return on, _Ref(st.scene), _Ref(st.transfer), _Ref(self.frame)
        if k == "robot":
            q = st.robot_q
            return on, None if q is None else tuple(np.round(np.asarray(q, float).reshape(-1), 6))
        if k == "object":
            cur = self._object_rollout()
            return on, None if cur is None else (_Ref(cur[0]), len(cur[0].get("object_q") or ()), cur[1])
        if k == "source":
            return on, _Ref(st.transfer), st.preview_entry, _Ref(self.frame)
        if k in ("parts",):
            return on, _Ref(st.transfer)
        if k == "contact":
            res = st.transfer
            cands = len(getattr(res, "candidates", None) or ()) if getattr(res, "ambiguous", False) else 0
            return on, _Ref(res), _Ref(st.preview), cands, _Ref(self.frame)
        if k == "trajectory":
            return on, _Ref(st.transfer), _Ref(st.preview)
        if k == "samples":
            sv = st.samples_view
            theta = (st.session.settings or {}).get("theta")
            extra = None if not sv else (_Ref(sv), sv.get("step_shown"), tuple(sorted((sv.get("show") or {}).items())))
            return on, _Ref(st.transfer), theta, extra, self.options["rings"]
        if k == "rollout":
            rv = st.live if st.live is not None else st.rollout_view
            if not rv:
                return on, None
            return on, _Ref(rv), st.live is not None, st.replay_k, len(rv.get("tcp") or ()), len(rv.get("chunks") or ())
        raise KeyError(k)

    def _on(self, k: str) -> bool:
        """Whether layer ``k`` is drawn: its toggle, and no demonstration shown in its place (the Demos tab
        hides the tab's scene while it shows a demo; the robot then shows the demo's joints)."""
        return bool(self.visible[k]) and (k == "robot" or not self.demo_active)

    def show_demo(self, active: bool, q=None) -> None:
        """The Demos tab's view: ``active`` hides every layer but the robot, drawn at ``q`` (9,) joints."""
        self.demo_active = bool(active)
        self.demo_q = None if q is None else [float(x) for x in np.asarray(q).reshape(-1)]
        self.sync()

    def _object_drawn(self) -> bool:
        """Whether the object layer shows the object's model now (then the scene cloud leaves its points out)."""
        return self.object_model is not None and self._object_key not in (None, "bad")

    def reset_camera(self) -> None:
        if self.frame is None:
            return
        _, _, pos, look = self.frame
        cam = self.ctx.client.camera
        cam.position = tuple(map(float, pos))
        cam.look_at = tuple(map(float, look))
        cam.up_direction = (0.0, 0.0, 1.0)

    def frame_points(self, pts, margin: float = 2.2, direction=None) -> None:
        """Point the browser's camera at ``pts`` (M, 3) from the scene camera's side (or from ``direction``,
        a world vector from the points toward the camera), near enough that their extent fills about half the
        view (samples at the scene's start are a few centimetres long)."""
        pts = np.asarray(pts, float).reshape(-1, 3)
        pts = pts[np.isfinite(pts).all(1)]
        if not len(pts):
            return
        center = pts.mean(0)
        extent = max(float(np.linalg.norm(pts.max(0) - pts.min(0))), 0.15)
        scene = self.ctx.state.scene
        away = (np.asarray(direction, float).copy() if direction is not None else
                (scene.cam_to_world[:3, 3] - center) if scene is not None else np.array([-1.0, -1.0, 0.8]))
        away[2] = max(away[2], 0.3 * np.linalg.norm(away[:2]))
        away /= max(np.linalg.norm(away), 1e-9)
        cam = self.ctx.client.camera
        cam.look_at = tuple(map(float, center))
        cam.position = tuple(map(float, center + margin * extent * away))
        cam.up_direction = (0.0, 0.0, 1.0)

    # ------------------------------------------------------------------ geometry of the view
    def _compute_frame(self) -> None:
        st = self.ctx.state
        scene = st.scene
        if scene is None:
            self.frame = None
            return
        obj = scene.point_cloud(scene.mask > 0) if scene.mask is not None and (scene.mask > 0).any() else scene.point_cloud()
        center = obj.mean(0)  # of the scene alone: the image plane and the inset stay put while the contact moves
        cam_p = scene.cam_to_world[:3, 3]
        d = center - cam_p
        d[2] = 0.0
        d /= max(np.linalg.norm(d), 1e-9)
        right = np.cross(d, [0.0, 0.0, 1.0])
        # the robot base sits at the world origin: put the inset on the side away from it
        if np.dot(-center, right) > 0:
            right = -right
        inset = center + 0.5 * right + np.array([0.0, 0.0, 0.0])
        image = center - 0.55 * right + np.array([0.0, 0.0, 0.5])
        back = cam_p - center
        pos = center + 1.2 * back + np.array([0.0, 0.0, 0.45])
        self.frame = (inset, image, pos, center)

    # ------------------------------------------------------------------ layers
    def _draw_scene(self) -> None:
        s = self._s
        scene = self.ctx.state.scene
        self._scene_drops_object = False
        if scene is None or not self._on("scene"):
            return
        self._scene_drops_object = self._object_drawn()
        pts, cols = scene_cloud(scene, self._scene_drops_object, self.ctx.config.max_points)
        s.add_point_cloud("/scene/cloud", points=pts.astype(np.float32), colors=cols, point_size=0.004, point_shape="rounded")
        T = scene.cam_to_world
        fov = 2 * np.arctan2(scene.height / 2, scene.K[1, 1])
        s.add_camera_frustum("/scene/camera", fov=float(fov), aspect=scene.width / scene.height, scale=0.04, thickness=0.003,
                             wxyz=rotation_wxyz(T[:3, :3]), position=T[:3, 3], color=(90, 90, 90))
        self.messages += 2

    def _draw_image(self) -> None:
        s = self._s
        st = self.ctx.state
        if st.scene is None or not self._on("image") or self.frame is None:
            self.image_pose = None
            return
        img = annotated_image(st.scene, st.transfer)
        H, W = img.shape[:2]
        step = max(1, W // 320)  # about 320 px wide: enough to aim a click, a small message
        small = np.ascontiguousarray(img[::step, ::step])
        w_m = IMAGE_WIDTH_M
        h_m = w_m * H / W
        _, center, pos, _ = self.frame
        n = pos - center
        n[2] = 0.0
        n /= max(np.linalg.norm(n), 1e-9)
        right = np.cross([0.0, 0.0, 1.0], n)
        up = np.cross(n, right)
        # viser lays the image in its local XY plane with row 0 at -y (seen in the browser: OpenCV-like), so
        # local x = image u (right), local y = image v (down), local z = x × y, away from the viewer
        R = np.stack([right, -up, -n], axis=1)
        h = s.add_image("/image/plane", small, render_width=w_m, render_height=h_m, format="jpeg", jpeg_quality=85,
                        wxyz=rotation_wxyz(R), position=center)
        s.add_label("/image/label", "camera image: click to set the contact", position=center + up * (h_m / 2 + 0.03),
                    font_screen_scale=0.8, anchor="bottom-center")
        self.image_pose = (center, right, up, w_m, h_m, W, H)
        self.messages += 2

        @h.on_click
        def _(event):
            uv = self.image_pixel(event.ray_origin, event.ray_direction)
            if uv is not None and self.on_image_click is not None:
                self.on_image_click(*uv)

    def image_pixel(self, origin, direction):
        """Pixel (u, v) of the camera image where a click ray meets the image plane, or None."""
        if self.image_pose is None:
            return None
        center, right, up, w_m, h_m, W, H = self.image_pose
        o, d = np.asarray(origin, float), np.asarray(direction, float)
        n = np.cross(right, up)
        den = float(np.dot(d, n))
        if abs(den) < 1e-9:
            return None
        t = float(np.dot(center - o, n)) / den
        p = o + t * d - center
        x, y = float(np.dot(p, right)), float(np.dot(p, up))
        u = int(round((x / w_m + 0.5) * (W - 1)))
        v = int(round((0.5 - y / h_m) * (H - 1)))
        if not (0 <= u < W and 0 <= v < H):
            return None
        return u, v

    def pixel_point(self, u: float, v: float) -> np.ndarray | None:
        """World point of image pixel (u, v) on the image plane (tests aim clicks with it)."""
        if self.image_pose is None:
            return None
        center, right, up, w_m, h_m, W, H = self.image_pose
        return center + right * (u / (W - 1) - 0.5) * w_m + up * (0.5 - v / (H - 1)) * h_m

    def _draw_robot(self) -> None:
        q = self.demo_q if self.demo_active else self.ctx.state.robot_q
        if q is None and self.robot is None:
            return
        if self.robot is None:
            from viser.extras import ViserUrdf

            from web_panels.scene_panel import panda_urdf

            self.robot = ViserUrdf(self.ctx.client, panda_urdf(), root_node_name="/robot")
        self.robot.show_visual = bool(self._on("robot"))
        if q is not None:
            self.robot.update_cfg(np.asarray(q, dtype=np.float64).reshape(-1)[:8])
        self.messages += 1

    def _object_rollout(self):
        """(rollout view or live record, step shown) when the object layer has a state to show, else None."""
        st = self.ctx.state
        rv = st.live if st.live is not None else st.rollout_view
        if not self._on("object") or not rv or not rv.get("object") or not rv.get("object_q"):
            return None
        n = len(rv["object_q"])
        k = n - 1 if st.live is not None or st.replay_k is None else min(int(st.replay_k), n - 1)
        return rv, k

    def _draw_object(self) -> None:
        """The rollout's articulated object (its URDF) at the shown state: the drawer / door opens live."""
        cur = self._object_rollout()
        if cur is None:
            self._remove_object()
            return
        rv, k = cur
        obj = rv["object"]
        try:  # a session file's values: checked here, a bad one leaves the layer empty with a message
            pose = np.asarray(obj.get("pose") if obj.get("pose") is not None else np.eye(4), dtype=float).reshape(4, 4)
            key = (str(obj["category"]), int(obj["seed"]), tuple(np.round(pose, 6).ravel()))
            q = [float(x) for x in rv["object_q"][k]]
            names = [str(n) for n in obj["joints"]]
            if not np.isfinite(pose).all() or len(q) != len(names):
                raise ValueError("pose or joint values do not fit")
            if key != self._object_key or self.object_model is None:
                self._build_object(key, pose)
        except (KeyError, TypeError, ValueError, IndexError, OSError) as exc:
            if self._object_key != "bad":
                self.ctx.error("Cannot show the rollout's object", f"{type(exc).__name__}: {exc}")
            self._remove_object()
            self._object_key = "bad"
            return
        values = dict(zip(names, q))
        cfg = np.array([float(values.get(n, 0.0)) for n in self.object_model.get_actuated_joint_names()])
        if self.object_cfg is None or not np.array_equal(cfg, self.object_cfg):
            self.object_model.update_cfg(cfg)
            self.messages += 1
        self.object_cfg = cfg

    def _remove_object(self) -> None:
        if self._object_root is not None:
            self._drop_stale({"root": self._object_root}, {})  # its frames and meshes with it
        self._object_root, self.object_model = None, None
        self._object_key, self.object_cfg = None, None

    def _build_object(self, key, pose) -> None:
        """The object's URDF model under a fresh ``/object/b<n>`` (a name never used before in this tab, so
        no removal of an earlier build can race with it), placed at ``pose`` (4, 4) object -> world."""
        from pathlib import Path

        from viser.extras import ViserUrdf

        from afford_studio.assets.cache import get_asset

        self._remove_object()
        urdf = Path(get_asset(key[0], key[1]).urdf)  # the catalog's own file (category checked there)
        self._object_builds += 1
        root = f"/object/b{self._object_builds}"
        self._object_root = self.ctx.client.scene.add_frame(root, show_axes=False, wxyz=rotation_wxyz(pose[:3, :3]),
                                                            position=pose[:3, 3])
        self.object_model = ViserUrdf(self.ctx.client, urdf, root_node_name=root)
        self._object_key = key
        self.messages += 2

    def _draw_source(self) -> None:
        s = self._s
        st = self.ctx.state
        from web_panels import resources

        mem = resources.memory(self.ctx.resources)
        eid = st.transfer.source.id if st.transfer is not None else st.preview_entry
        on = self._on("source") and self.frame is not None and eid is not None and eid in mem
        if not on:
            return
        e = mem[eid]
        scene = e.scene
        pts, cols, _ = scene.point_cloud(scene.mask > 0, with_color=True)
        pts, cols = subsample(pts, cols, 12000)
        anchor = self.frame[0]
        to_inset = lambda p: (np.asarray(p) - e.contact) * INSET_SCALE + anchor  # noqa: E731
        s.add_point_cloud("/source/cloud", points=to_inset(pts).astype(np.float32), colors=cols, point_size=0.003)
        s.add_icosphere("/source/contact", radius=0.008, color=SOURCE_COLOR, position=to_inset(e.contact))
        s.add_line_segments("/source/trajectory", polyline_segments(to_inset(e.trajectory)), colors=SOURCE_COLOR, thickness=0.004)
        used = "transfer source" if st.transfer is not None else "memory preview"
        s.add_label("/source/label", f"{used}: {e.id} (half size)", position=to_inset(e.contact) + [0, 0, 0.2],
                    font_screen_scale=0.8, anchor="bottom-center")
        self.messages += 4

    def _draw_parts(self) -> None:
        s = self._s
        res = self.ctx.state.transfer
        if res is None or not self._on("parts"):
            return
        if len(res.part_points):
            p, _ = subsample(np.asarray(res.part_points), None, 8000)
            s.add_point_cloud("/parts/target", points=p.astype(np.float32), colors=TARGET_COLOR, point_size=0.004)
        if len(res.source_part_points):
            q, _ = subsample(np.asarray(res.source_part_points), None, 8000)
            aligned = res.aligned_source_points(q)
            s.add_point_cloud("/parts/source_aligned", points=aligned.astype(np.float32), colors=ALIGNED_COLOR,
                              point_size=0.002)  # smaller than the target's points: the red part shows through
        self.messages += 2

    def _draw_contact(self) -> None:
        s = self._s
        res = self.ctx.state.transfer
        on = res is not None and self._on("contact")
        if not on:
            if self.gizmo is not None:
                self.gizmo.visible = False
            return
        pv = self.ctx.state.preview
        c = np.asarray(pv["c3d"] if pv is not None else res.c3d, dtype=float)
        # drawn on top of the part clouds (no depth test) so it is never hidden by them
        s.add_icosphere("/contact/marker", radius=0.014, color=CONTACT_COLOR, position=c)
        text = "contact (recomputing parts + ICP…)" if pv is not None else "contact" + (" (corrected)" if res.overridden else "")
        s.add_label("/contact/label", text, position=c + [0, 0, 0.04], font_screen_scale=0.8, anchor="bottom-center")
        if self.frame is not None:
            src = (np.asarray(res.source.contact) - res.source.contact) * INSET_SCALE + self.frame[0]
            s.add_line_segments("/contact/correspondence", np.array([[src, c]], dtype=np.float32),
                                colors=(150, 150, 150), thickness=0.002)
        self.messages += 3
        self._draw_candidates(res, c)
        if self.gizmo is None:
            self.gizmo = self.ctx.client.scene.add_transform_controls("/gizmo", scale=0.16, line_width=4.0, disable_rotations=True,
                                                  depth_test=False, position=tuple(c))
            self.gizmo_drag = False

            @self.gizmo.on_drag_start
            def _(_):
                self.gizmo_drag = True

            @self.gizmo.on_drag_end
            def _(_):
                self.gizmo_drag = False
                if self.on_gizmo is not None:
                    self.on_gizmo(np.asarray(self.gizmo.position, dtype=float))
        else:
            self.gizmo.visible = True
            if not getattr(self, "gizmo_drag", False):
                self.gizmo.position = tuple(map(float, c))
        self.messages += 1

    def _draw_candidates(self, res, chosen) -> None:
        """An ambiguous transfer's other candidate parts as clickable markers (a click makes it the contact)."""
        if not getattr(res, "ambiguous", False):
            return
        s = self._s
        for i, cand in enumerate(getattr(res, "candidates", None) or []):
            p = np.asarray(cand.contact, dtype=float)
            if np.linalg.norm(p - chosen) < 0.01:  # the chosen one is the contact marker itself
                continue
            h = s.add_icosphere(f"/contact/candidate_{i}", radius=0.012, color=CANDIDATE_COLOR, position=p)
            s.add_label(f"/contact/candidate_{i}/label", f"candidate {i + 1} (score {cand.score:.2f})",
                        position=(0.0, 0.0, 0.035), font_screen_scale=0.7, anchor="bottom-center")
            self.messages += 2

            @h.on_click
            def _(_, p=p):
                if self.on_candidate is not None:
                    self.on_candidate(p)

    def _draw_trajectory(self) -> None:
        s = self._s
        res = self.ctx.state.transfer
        if res is None or not self._on("trajectory"):
            return
        pv = self.ctx.state.preview
        tau = np.asarray(pv["tau"] if pv is not None else res.tau)
        s.add_line_segments("/trajectory/line", polyline_segments(tau), colors=TRAJ_COLOR, thickness=0.008)
        s.add_point_cloud("/trajectory/waypoints", points=tau.astype(np.float32), colors=TRAJ_COLOR, point_size=0.014,
                          point_shape="circle")
        self.messages += 2

    def _draw_samples(self) -> None:
        s = self._s
        st = self.ctx.state
        sv = st.samples_view
        if not self._on("samples"):
            return
        theta = (st.session.settings or {}).get("theta")
        if st.transfer is not None and theta:
            s.add_icosphere("/samples/theta", radius=float(theta), color=ACTIVE_COLOR, opacity=0.12, position=st.transfer.c3d)
            self.messages += 1
        if not sv:
            return
        if sv.get("obs_cloud"):
            s.add_point_cloud("/samples/observation", points=np.asarray(sv["obs_cloud"], np.float32), colors=OBS_COLOR,
                              point_size=0.006, point_shape="circle")
            self.messages += 1
        k = sv.get("step_shown", len(sv["tcp"]["guided"]) - 1 if "guided" in sv["tcp"] else 0)
        for mode in ("unguided", "guided"):
            if mode not in sv["tcp"] or not sv.get("show", {}).get(mode, True):
                continue
            steps = sv["tcp"][mode]  # (S+1, B, T, 3)
            tcp = np.asarray(steps[min(k, len(steps) - 1)], dtype=np.float32)
            if mode == "guided":
                tcp = tcp + GUIDED_LIFT  # a hair above the unguided path: both stay visible where they overlap
            width, color = SAMPLE_STYLE[mode]
            segs = np.concatenate([polyline_segments(p) for p in tcp])
            s.add_line_segments(f"/samples/{mode}/paths", segs, colors=color, thickness=width)
            self.messages += 1
            if mode == "guided" and self.options.get("rings", True) and sv.get("active_rows") is not None:
                act = np.asarray(sv["active_rows"], bool)  # (S, B, T): rows guidance acted on, per denoising step
                upto = act[:k].any(0) if k else np.zeros(tcp.shape[:2], bool)
                rings = path_rings(tcp, upto)
                if len(rings):
                    s.add_line_segments("/samples/guided/rings", rings, colors=ACTIVE_COLOR, thickness=0.0015)
                    self.messages += 1

    def _draw_rollout(self) -> None:
        s = self._s
        st = self.ctx.state
        if not self._on("rollout"):
            return
        rv = st.live if st.live is not None else st.rollout_view
        if not rv or not rv.get("tcp"):
            return
        k = len(rv["tcp"]) - 1 if st.live is not None or st.replay_k is None else min(st.replay_k, len(rv["tcp"]) - 1)
        tcp = np.asarray(rv["tcp"][: k + 1], dtype=np.float32)
        if len(tcp) > 1:
            s.add_line_segments("/rollout/tcp", polyline_segments(tcp), colors=ROLLOUT_COLOR, thickness=0.004)
            self.messages += 1
        chunks = [c for c in rv.get("chunks", []) if c.get("step", 0) <= k]
        if chunks and chunks[-1].get("tcp_full"):
            p = np.asarray(chunks[-1]["tcp_full"], dtype=np.float32)
            color = ACTIVE_COLOR if chunks[-1].get("guidance_active") else (120, 120, 120)
            s.add_line_segments("/rollout/chunk", polyline_segments(p), colors=color, thickness=0.003)
            self.messages += 1


def scene_cloud(scene, drop_object: bool, max_points: int):
    """The scene layer's cloud: points (N, 3) and colours, far floor cut, at most ``max_points``; without the
    object's own (first-frame) points when ``drop_object`` (the object layer shows the object then)."""
    keep = (scene.mask == 0) if drop_object and scene.mask is not None else None
    pts, cols, _ = scene.point_cloud(keep, with_color=True)
    near = np.all((pts > [-0.6, -1.2, -0.05]) & (pts < [1.8, 1.2, 2.0]), axis=1)  # drop far-away floor
    return subsample(pts[near], cols[near], max_points)


GUIDED_LIFT = np.array([0.0, 0.0, 0.002], np.float32)
SAMPLE_STYLE = {"unguided": (0.009, UNGUIDED_COLOR), "guided": (0.0035, GUIDED_COLOR)}  # width (m), colour
RING_RADIUS = 0.007


def path_rings(paths: np.ndarray, rows: np.ndarray, radius: float = RING_RADIUS, n: int = 12) -> np.ndarray:
    """Small rings threaded on sample paths: for each selected row (``rows`` (B, T) bool) of ``paths``
    (B, T, 3) a circle of ``radius`` around the path point, in the plane normal to the path there; as line
    segments (R * n, 2, 3)."""
    paths = np.asarray(paths, np.float64)
    out = []
    ang = np.linspace(0.0, 2 * np.pi, n + 1)
    for b, t in zip(*np.nonzero(np.asarray(rows, bool))):
        p = paths[b]
        tan = p[min(t + 1, len(p) - 1)] - p[max(t - 1, 0)]
        tan = tan / np.linalg.norm(tan) if np.linalg.norm(tan) > 1e-9 else np.array([0.0, 0.0, 1.0])
        a = np.cross(tan, [0.0, 0.0, 1.0] if abs(tan[2]) < 0.9 else [1.0, 0.0, 0.0])
        a /= np.linalg.norm(a)
        c = np.cross(tan, a)
        circle = p[t] + radius * (np.cos(ang)[:, None] * a + np.sin(ang)[:, None] * c)  # (n + 1, 3)
        out.append(np.stack([circle[:-1], circle[1:]], axis=1))
    return np.concatenate(out).astype(np.float32) if out else np.zeros((0, 2, 3), np.float32)


def _q_key(q):
    return None if q is None else tuple(np.round(np.asarray(q, float).reshape(-1), 5))


def annotated_image(scene, res) -> np.ndarray:
    """The camera image (H, W, 3) uint8 with the target part's outline, the contact and the projected
    trajectory drawn on it."""
    img = np.array(scene.color[..., :3], dtype=np.uint8, copy=True)
    H, W = img.shape[:2]
    if res is None:
        return img
    pm = np.asarray(res.part_mask, bool)
    if pm.shape == (H, W) and pm.any():
        inner = pm.copy()
        inner[1:] &= pm[:-1]
        inner[:-1] &= pm[1:]
        inner[:, 1:] &= pm[:, :-1]
        inner[:, :-1] &= pm[:, 1:]
        edge = pm & ~inner
        edge = edge | np.roll(edge, 1, 0) | np.roll(edge, 1, 1)
        img[edge] = TARGET_COLOR
    uv = scene.world_to_pixel(np.asarray(res.tau))  # (N, 2)
    for a, b in zip(uv[:-1], uv[1:]):
        for t in np.linspace(0, 1, 40):
            _dot(img, a + t * (b - a), 2, TRAJ_COLOR)
    u, v = np.asarray(res.c2d, float)
    _dot(img, (u, v), 7, (0, 0, 0))
    _dot(img, (u, v), 5, CONTACT_COLOR)
    return img


def _dot(img, uv, r, color) -> None:
    H, W = img.shape[:2]
    u, v = int(round(uv[0])), int(round(uv[1]))
    if not (-r <= u < W + r and -r <= v < H + r):
        return
    ys, xs = np.ogrid[max(v - r, 0): min(v + r + 1, H), max(u - r, 0): min(u + r + 1, W)]
    m = (ys - v) ** 2 + (xs - u) ** 2 <= r * r
    img[max(v - r, 0): min(v + r + 1, H), max(u - r, 0): min(u + r + 1, W)][m] = color
