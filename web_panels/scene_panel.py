"""Scene panel: load an RGB-D scene folder (inside the allowed roots) or capture one from the simulator;
draw its coloured point cloud, the camera frustum with its image, and the Panda at its joints."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from afford_studio.perception.rgbd import RGBDScene, load_scene
from web_panels.context import TabContext
from web_panels.draw import rotation_wxyz, subsample
from web_panels.paths import check_files_inside, find_scene_folders, resolve_inside


def _panda_urdf():
    import yourdfpy

    from afford_studio.robot import panda_paths

    p = panda_paths()

    def handler(fname: str) -> str:
        # package://example-robot-data/... lives under <site-packages>/cmeel.prefix/share/
        if fname.startswith("package://"):
            return os.path.join(p.package_dir, fname[len("package://"):])
        return yourdfpy.filename_handler_magic(fname, dir=os.path.dirname(p.urdf))

    return yourdfpy.URDF.load(p.urdf, filename_handler=handler, load_meshes=True)


class ScenePanel:
    """Loads scenes and owns the 3D drawing of the scene itself (cloud, camera, robot)."""

    def __init__(self, ctx: TabContext):
        self.ctx = ctx
        gui = ctx.client.gui
        self.robot = None
        with gui.add_folder("Load a scene folder"):
            self.known = gui.add_dropdown("Known scenes", options=self._known_options(), hint="scene folders under the workspace")
            self.path = gui.add_text("Folder", "", hint="a path inside the workspace or sessions folders")
            self.load_button = gui.add_button("Load scene", icon="folder-open")
            self.refresh_button = gui.add_button("Refresh list", icon="refresh")
        with gui.add_folder("Capture from the simulator", expand_by_default=False):
            self.task = gui.add_dropdown("Task", options=("OpenDoor", "PullDrawer"))
            self.category = gui.add_dropdown("Category", options=self._categories("OpenDoor"))
            self.seed = gui.add_number("Seed", 0, min=0, step=1)
            self.level = gui.add_dropdown("Noise level", options=("easy", "median", "hard"))
            self.capture_button = gui.add_button("Capture", icon="camera")
        self.progress = gui.add_progress_bar(0.0, visible=False, animated=True)
        self.info = gui.add_markdown("*no scene loaded*")
        self.known.on_update(lambda _: setattr(self.path, "value", self.known.value) if self.known.value != "(none)" else None)
        self.load_button.on_click(lambda _: self.load(self.path.value))
        self.refresh_button.on_click(lambda _: self.refresh())
        self.task.on_update(lambda _: self._set_categories())
        self.capture_button.on_click(lambda _: self.capture())

    # ------------------------------------------------------------------ lists
    def _known_options(self) -> tuple[str, ...]:
        folders = find_scene_folders(self.ctx.config.roots)
        return tuple(str(f) for f in folders) or ("(none)",)

    def refresh(self) -> None:
        self.known.options = self._known_options()

    def _categories(self, task: str) -> tuple[str, ...]:
        try:
            from afford_studio.sim.capture import categories_for_task

            return tuple(categories_for_task(task)) or ("(none)",)
        except Exception:
            return ("(none)",)

    def _set_categories(self) -> None:
        self.category.options = self._categories(self.task.value)

    # ------------------------------------------------------------------ actions
    def load(self, text: str):
        """Load the scene folder typed or picked in the browser (confined to the allowed roots)."""
        try:
            folder = check_files_inside(resolve_inside(text, self.ctx.config.roots), self.ctx.config.roots)
            scene = load_scene(folder)
        except ValueError as exc:  # PathNotAllowed, SceneFileError
            self.ctx.error("Could not load the scene", exc)
            return None
        self.set_scene(scene, folder)
        return scene

    def capture(self):
        task, cat, seed, level = self.task.value, self.category.value, int(self.seed.value), self.level.value
        out = self.ctx.config.scenes_dir / f"{task}_{cat}_{seed}_{level}"

        def job(report):
            from afford_studio.sim.capture import capture_scene

            report(0.1, f"rendering {cat} #{seed}")
            with self.ctx.resources.sim_lock:
                res = capture_scene(task, cat, seed, out, level=level)
            report(0.9, "loading")
            return res

        return self.ctx.run_job("Capture", job, on_done=lambda res: self.set_scene(res.scene, res.folder), progress=self.progress)

    def set_scene(self, scene: RGBDScene, folder: Path | None) -> None:
        with self.ctx.lock:
            st = self.ctx.state
            st.scene, st.scene_path = scene, folder
            st.transfer, st.samples, st.rollout, st.retrieved = None, {}, None, []
            st.session.scene_path = str(folder) if folder else None
            st.session.contact_override = None
            if scene.meta.get("task") in ("OpenDoor", "PullDrawer"):
                st.session.task = scene.meta["task"]
            st.dirty = True
        self.draw(scene)
        n_obj = int((scene.mask > 0).sum()) if scene.mask is not None else 0
        meta = scene.meta
        self.info.content = (
            f"**{folder.name if folder else 'scene'}** — {scene.width}x{scene.height}, "
            f"object pixels {n_obj}  \ntask {meta.get('task', '?')}, category {meta.get('category', '?')}, seed {meta.get('seed', '?')}"
        )
        self.ctx.emit("scene_changed")

    # ------------------------------------------------------------------ drawing
    def draw(self, scene: RGBDScene) -> None:
        s = self.ctx.client.scene
        pts, cols, _ = scene.point_cloud(with_color=True)
        near = np.all((pts > [-0.6, -1.2, -0.05]) & (pts < [1.8, 1.2, 2.0]), axis=1)  # drop far-away floor
        pts, cols = subsample(pts[near], cols[near], self.ctx.config.max_points)
        s.add_point_cloud("/scene/cloud", points=pts.astype(np.float32), colors=cols, point_size=0.004, point_shape="rounded")
        T = scene.cam_to_world
        fy = scene.K[1, 1]
        fov = 2 * np.arctan2(scene.height / 2, fy)
        thumb = scene.color[::4, ::4]
        s.add_camera_frustum("/scene/camera", fov=float(fov), aspect=scene.width / scene.height, scale=0.08, thickness=0.004,
                             image=thumb, wxyz=rotation_wxyz(T[:3, :3]), position=T[:3, 3])
        # look at the object from behind and above the RGB-D camera
        target = scene.point_cloud(scene.mask > 0).mean(0) if scene.mask is not None and (scene.mask > 0).any() else pts.mean(0)
        back = T[:3, 3] - target
        self.ctx.client.camera.position = tuple(target + 1.35 * back + np.array([0.0, 0.0, 0.25]))
        self.ctx.client.camera.look_at = tuple(target)
        q = scene.meta.get("robot_qpos")
        self.set_robot(np.asarray(q) if q is not None else None)

    def set_robot(self, q: np.ndarray | None) -> None:
        """Show the Panda at joints q (9 values: 7 arm + 2 fingers)."""
        if q is None:
            return
        if self.robot is None:
            from viser.extras import ViserUrdf

            urdf = _panda_urdf()  # per tab: yourdfpy keeps the joint configuration inside the URDF
            self.robot = ViserUrdf(self.ctx.client, urdf, root_node_name="/robot")
        q = np.asarray(q, dtype=np.float64).reshape(-1)
        self.robot.update_cfg(q[:8])
