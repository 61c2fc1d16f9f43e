"""Scene panel: load an RGB-D scene folder (inside the allowed roots) or capture one from the simulator, choose
the task the scene is for (from its meta.json when present, never inherited from the previous scene), the
layer list with visibility toggles and a colour legend, and the reset-view button."""

from __future__ import annotations

import os
import time
from pathlib import Path

from afford_studio.perception.rgbd import RGBDScene, load_scene
from web_panels.context import TabContext
from web_panels.inputs import MAX_SEED, InputError, parse_int
from afford_studio.assets.splits import TASKS
from web_panels.paths import check_files_inside, find_scene_folders, resolve_inside
from web_panels.view import LAYERS, legend_html

CHOOSE = "(choose the task)"


def panda_urdf():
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
    """Loads scenes; owns the task choice, the layer toggles and the camera reset."""

    def __init__(self, ctx: TabContext):
        self.ctx = ctx
        gui = ctx.client.gui
        self.task = ctx.dropdown("Task", options=(CHOOSE, *TASKS), hint="what the scene is for; retrieval and rollouts use it")
        with gui.add_folder("Load a scene folder"):
            self.known = ctx.dropdown("Known scenes", options=self._known_options(), hint="scene folders of the workspace")
            self.path = gui.add_text("Folder", "", hint="a path inside the workspace (relative or absolute)")
            self.load_button = gui.add_button("Load scene", icon="folder-open")
            self.refresh_button = gui.add_button("Refresh list", icon="refresh")
        with gui.add_folder("Capture from the simulator", expand_by_default=False):
            self.cap_task = ctx.dropdown("Capture task", options=TASKS)
            self.category = ctx.dropdown("Category", options=self._categories("OpenDoor"))
            self.seed = gui.add_text("Seed", "0", hint=f"the object instance's seed, a whole number 0 to {MAX_SEED}")
            self.level = ctx.dropdown("Noise level", options=("easy", "median", "hard"))
            self.capture_button = gui.add_button("Capture", icon="camera")
        self.progress = gui.add_progress_bar(0.0, visible=False, animated=True)
        self.info = gui.add_markdown("*no scene loaded*")
        with gui.add_folder("View: layers and legend"):
            self.reset_view = gui.add_button("Reset view", icon="focus-centered", hint="frame the target object and the contact")
            self.layer_boxes = {}
            for layer in LAYERS:
                cb = gui.add_checkbox(layer.label, True)
                cb.on_update(lambda _, k=layer.key, cb=cb: ctx.view.set_visible(k, cb.value))
                self.layer_boxes[layer.key] = cb
            gui.add_html(legend_html())
        self.known.on_update(lambda _: setattr(self.path, "value", self.known.value) if self.known.value != "(none)" else None)
        self.load_button.on_click(lambda _: self.load_async(self.target()))
        self.refresh_button.on_click(lambda _: self.refresh())
        self.cap_task.on_update(lambda _: self._set_categories())
        self.capture_button.on_click(lambda _: self.capture())
        self.reset_view.on_click(lambda _: ctx.view.reset_camera())
        self.task.on_update(lambda _: self._task_chosen())

    # ------------------------------------------------------------------ lists
    def _known_options(self) -> tuple[str, ...]:
        """Scene folders of the workspace, relative to it; memory entries' scenes are not scenes to open."""
        ws = os.path.realpath(self.ctx.config.workspace)
        mem = os.path.realpath(self.ctx.config.memory_dir)
        out = []
        for f in find_scene_folders(self.ctx.config.roots):
            real = os.path.realpath(f)
            if real == mem or real.startswith(mem + os.sep):
                continue
            out.append(os.path.relpath(real, ws) if real.startswith(ws + os.sep) else str(f))
        return tuple(out) or ("(none)",)

    def refresh(self) -> None:
        self.known.options = self._known_options()

    def _categories(self, task: str) -> tuple[str, ...]:
        try:
            from afford_studio.sim.capture import categories_for_task

            return tuple(categories_for_task(task)) or ("(none)",)
        except Exception:
            return ("(none)",)

    def _set_categories(self) -> None:
        self.category.options = self._categories(self.cap_task.value)

    def _task_chosen(self) -> None:
        v = self.task.value
        with self.ctx.lock:
            st = self.ctx.state
            new = v if v in TASKS else None
            if new == st.session.task:
                return
            st.session.task = new
            st.dirty = True
        if self.ctx.state.transfer is not None:
            self.ctx.notify("Task changed", "retrieve again: the transfer shown was made for the other task", color="yellow")
        self.ctx.emit("task_changed")

    def set_task(self, task: str | None) -> None:
        """Show ``task`` in the dropdown (None: ask the user)."""
        self.task.value = task if task in TASKS else CHOOSE

    # ------------------------------------------------------------------ actions
    def read(self, text: str) -> tuple[RGBDScene, Path]:
        """Resolve (confined to the allowed roots) and read a scene folder; raises ValueError with the reason."""
        roots = self.ctx.config.roots
        folder = check_files_inside(resolve_inside(text, roots), roots)  # symlinked files inside count too
        return load_scene(folder), folder

    def load(self, text: str):
        """Load the scene folder typed or picked in the browser, now (the tests' and the default scene's path)."""
        t0 = time.perf_counter()
        try:
            scene, folder = self.read(text)
        except ValueError as exc:  # PathNotAllowed, SceneFileError
            self.ctx.error("Could not load the scene", exc)
            return None
        self.set_scene(scene, folder)
        self.ctx.record("Load scene", time.perf_counter() - t0)
        return scene

    def target(self) -> str:
        """What the Load button loads: the Folder field, or, while it is empty, the Known scenes choice."""
        typed = str(self.path.value or "").strip()
        if typed:
            return typed
        return self.known.value if self.known.value != "(none)" else ""

    def load_async(self, text: str):
        """The Load button: read the folder off the UI thread with a spinner."""
        def job(report):
            report(0.2, f"reading {text}")
            return self.read(text)

        return self.ctx.run_job("Load scene", job, on_done=lambda out: self.set_scene(*out), progress=self.progress)

    def capture(self):
        try:
            seed = parse_int(self.seed.value, "Seed", 0, MAX_SEED)
        except InputError as exc:
            self.ctx.error("Cannot capture", exc)
            return None
        task, cat, level = self.cap_task.value, self.category.value, self.level.value
        out = self.ctx.config.scenes_dir / f"{task}_{cat}_{seed}_{level}"

        def job(report):
            from afford_studio.sim.capture import capture_scene

            report(0.1, f"rendering {cat} #{seed}")
            with self.ctx.resources.sim_lock:
                res = capture_scene(task, cat, seed, out, level=level)
            report(0.9, "loading")
            return res

        return self.ctx.run_job("Capture", job, on_done=lambda res: self.set_scene(res.scene, res.folder), progress=self.progress)

    def set_scene(self, scene: RGBDScene, folder: Path | None, task: str | None = "meta", if_empty: bool = False) -> bool:
        """Make ``scene`` the tab's scene: everything derived from the previous one is dropped and redrawn.
        ``if_empty``: only when the tab has no scene yet (the on-connect default never replaces what the user
        loaded first). Returns whether the scene was set."""
        meta_task = scene.meta.get("task") if scene.meta.get("task") in TASKS else None
        chosen = meta_task if task == "meta" else task
        with self.ctx.lock:
            st = self.ctx.state
            if if_empty and st.scene is not None:
                return False
            st.scene, st.scene_path = scene, folder
            st.transfer, st.history, st.hist_i = None, [], -1
            st.samples, st.samples_view, st.rollout, st.rollout_view, st.live, st.replay_k = {}, None, None, None, None, None
            st.rollout_obs, st.rollout_obs_for, st.preview = None, None, None
            st.retrieved = []
            st.session.scene_path = self._rel(folder)
            st.session.contact_override, st.session.corrections = None, []
            st.session.source_entry, st.session.last_transfer = None, None
            st.session.last_samples, st.session.last_rollout = None, None
            st.session.task = chosen
            q = scene.meta.get("robot_qpos")
            st.robot_q = list(map(float, q)) if q is not None else None
            st.dirty = True
        self.set_task(chosen)
        self.ctx.changed()
        self.ctx.view.reset_camera()
        n_obj = int((scene.mask > 0).sum()) if scene.mask is not None else 0
        meta = scene.meta
        task_line = f"meta.json names task **{meta_task}**" if meta_task else "**no task in meta.json: choose one above**"
        self.info.content = (
            f"**{folder.name if folder else 'scene'}** — {scene.width}x{scene.height}, object pixels {n_obj}  \n"
            f"{task_line} · category {meta.get('category', '?')} · seed {meta.get('seed', '?')}"
        )
        if chosen is None:
            self.ctx.notify("Choose the task", "this scene's meta.json names no task: pick it on the Scene tab", color="yellow")
        self.ctx.emit("scene_changed")
        return True

    def load_default(self, folder: Path) -> bool:
        """The on-connect default scene, set only if the user has not loaded one meanwhile."""
        try:
            scene, real = self.read(str(folder))
        except ValueError as exc:
            self.ctx.error("Could not load the default scene", exc)
            return False
        return self.set_scene(scene, real, if_empty=True)

    def _rel(self, folder: Path | None) -> str | None:
        if folder is None:
            return None
        ws = os.path.realpath(self.ctx.config.workspace)
        real = os.path.realpath(folder)
        return os.path.relpath(real, ws) if real.startswith(ws + os.sep) else str(folder)

    # kept for panels that move the robot
    def set_robot(self, q) -> None:
        with self.ctx.lock:
            self.ctx.state.robot_q = None if q is None else [float(x) for x in q]
        self.ctx.changed("robot")

    @property
    def robot(self):
        return self.ctx.view.robot
