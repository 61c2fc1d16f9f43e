"""Demos panel: browse a demonstration dataset (a zarr replay store, ours or a DP / DP3 one) episode by
episode. Scrub a frame slider to see the stored point cloud, the robot at the stored joint positions, the
TCP path so far, the path the actions command, the demonstrated contact and trajectory, and the gripper;
add the episode to the affordance memory, or write it as a rerun recording (``dataset view``).

A demo is drawn under its own scene node ``/demos`` with the tab's scene hidden meanwhile ("Show the demo"
toggle; the robot then shows the demo's joints and the tab's own state is left as it was). The sliders are
bounded by the store's episodes and the episode's frames; a value past them (a client may send any) is
clamped back with a message. A workspace without a store says how to make one."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np

from web_panels import resources
from web_panels.context import TabContext
from web_panels.draw import SOURCE_COLOR, TRAJ_COLOR, polyline_segments, subsample
from web_panels.paths import resolve_inside

ACTION_COLOR = (180, 80, 255)
TCP_COLOR = (120, 120, 120)


def no_store_hint(workspace: Path) -> str:
    """What the tab says on a workspace without a demonstration store: how to make one."""
    return ("*no demonstration store (`*.zarr`) in this workspace yet.* Record a few scripted-expert demos with  \n"
            f"`afford-studio collect --task OpenDoor --episodes 3 --out {Path(workspace) / 'demos' / 'opendoor.zarr'}`  \n"
            "then type its path above and press Open dataset.")


def number_text(v) -> str:
    """A stored value for the UI: floats to 3 decimals (a store keeps float64 openings), the rest as is."""
    if isinstance(v, (float, np.floating)):
        return f"{float(v):.3f}"
    return str(v)


def find_stores(roots: list[Path], limit: int = 100) -> list[Path]:
    """Zarr stores (folders named ``*.zarr``) under the roots, newest first, skipping temp folders."""
    found: list[Path] = []
    for root in roots:
        if not root.is_dir():
            continue
        for p in root.rglob("*.zarr"):
            if p.is_dir() and not any(part.startswith(".") for part in p.relative_to(root).parts):
                found.append(p)
    found.sort(key=lambda p: p.stat().st_mtime, reverse=True)
    return found[:limit]


class DemosPanel:
    def __init__(self, ctx: TabContext, panels: dict):
        self.ctx, self.panels = ctx, panels
        gui = ctx.client.gui
        stores = [str(p) for p in find_stores(ctx.config.roots)]
        self.path = gui.add_text("Dataset (.zarr)", initial_value=stores[0] if stores else "")
        self.open_button = gui.add_button("Open dataset", icon="folder-open")
        self.summary = gui.add_markdown("*open a dataset*" if stores else no_store_hint(ctx.config.workspace))
        self.show_demo = gui.add_checkbox("Show the demo (hides the current scene)", True)
        self.episode = gui.add_slider("Episode", min=0, max=1, step=1, initial_value=0, disabled=True)
        self.frame = gui.add_slider("Frame", min=0, max=1, step=1, initial_value=0, disabled=True)
        self.details = gui.add_markdown("")
        self.add_button = gui.add_button("Add episode to memory", icon="database-plus", disabled=True)
        self.rrd_button = gui.add_button("Write rerun recording", icon="movie", disabled=True)
        self.progress = gui.add_progress_bar(0.0, visible=False, animated=True)
        self.open_button.on_click(lambda _: self.open(self.path.value))
        self.episode.on_update(lambda _: self.show_episode())
        self.frame.on_update(lambda _: self.show_frame())
        self.show_demo.on_update(lambda _: self._demo_view())
        self.add_button.on_click(lambda _: self.add_to_memory())
        self.rrd_button.on_click(lambda _: self.write_rrd())
        self.store: Path | None = None
        self.infos: list[dict] = []
        self.ep: dict | None = None  # arrays of the shown episode
        self._header = ""
        self._shown: int | None = None  # the episode drawn now
        self.last_rrd: Path | None = None
        self.last_entry: str | None = None
        self._draw_lock = threading.RLock()  # slider callbacks run on viser's worker threads
        self.clamped: list[tuple] = []  # (slider, value) put back by _clamp (tests)
        self._root = None  # the /demos frame every demo node hangs from (hidden with the demo view)
        ctx.on("scene_changed", lambda: self.show_demo.__setattr__("value", False) if self.ep is not None else None)

    # ------------------------------------------------------------------ dataset and episode
    def open(self, text: str):
        """Open a dataset store under the roots (a background job with a spinner: zarr metadata + the first
        episode's frame)."""
        from afford_studio.data.replay import episode_infos, open_replay, store_settings

        try:
            path = resolve_inside(text, self.ctx.config.roots)
        except Exception as exc:
            self.ctx.error("Cannot open the dataset", exc)
            return None

        def job(report):
            infos = episode_infos(path)  # errors: "Open dataset failed: <the store's problem>"
            settings = store_settings(open_replay(path))
            if not infos:
                raise ValueError(f"{path} holds no committed episodes")
            return infos, settings

        def done(out) -> None:
            infos, settings = out
            self.store, self.infos = path, infos
            self.summary.content = (f"**{path.name}**: {len(infos)} episodes, {infos[-1]['end']} frames, "
                                    f"{settings['n_points']} points, fps {settings['fps'] or '?'}")
            self.episode.max = max(1, len(infos) - 1)  # viser sliders need max > min (one episode: clamped)
            self.episode.disabled = len(infos) == 1
            self.episode.value = 0
            for b in (self.add_button, self.rrd_button):
                b.disabled = False
            self.show_episode(force=True)

        return self.ctx.run_job("Open dataset", job, on_done=done, progress=self.progress)

    def show_episode(self, force: bool = False) -> None:
        with self._draw_lock:
            e = self._clamp(self.episode, len(self.infos), "Episode")
            if e is None:
                return
            if force or e != self._shown:  # repeated callbacks for the same episode keep the frame
                self._shown = e
                self._show_episode()

    def _clamp(self, slider, n: int, what: str) -> int | None:
        """The slider's index within 0..n-1 (None when there is nothing); a value past the end is put back
        to the last index with a message (the slider's max is at least 1, a client may send anything)."""
        if n <= 0:
            return None
        try:
            v = int(slider.value)
        except (TypeError, ValueError):
            v = -1
        if 0 <= v < n:
            return v
        last = n - 1 if v >= n else 0
        self.clamped.append((what, slider.value))
        self.ctx.notify(f"{what} {slider.value} does not exist", f"this store has {what.lower()}s 0 to {n - 1}; "
                        f"showing {last}", color="yellow")
        slider.value = last  # its callback shows that one
        return None

    def _show_episode(self) -> None:
        from afford_studio.data.replay import open_replay
        from afford_studio.robot.panda import Panda

        if self.store is None:
            return
        e = self._shown
        info = self.infos[e]
        root = open_replay(self.store)
        s, t = info["start"], info["end"]
        ep = {k: np.asarray(root[f"data/{k}"][s:t]) for k in ("state", "action", "point_cloud", "contact", "trajectory")
              if f"data/{k}" in root}
        panda = Panda()
        ep["action_tcp"] = np.stack([panda.fk_pos(a.astype(np.float64)) for a in ep["action"]])  # (L, 3)
        L = t - s
        self.frame.max = max(1, L - 1)
        self.frame.disabled = L == 1
        if self.frame.value > L - 1:  # keep the frame index across episodes where it exists
            self.frame.value = L - 1
        keys = ("task", "object_id", "split", "level", "seed", "noise_seed", "opening")
        self._header = (f"episode **{e}**: {L} steps  \n"
                        + " · ".join(f"{k} {number_text(info[k])}" for k in keys if info.get(k) is not None))
        sc = self.ctx.client.scene
        if self._root is None:
            self._root = sc.add_frame("/demos", show_axes=False)
        sc.add_line_segments("/demos/action_path", polyline_segments(ep["action_tcp"]), colors=ACTION_COLOR,
                             thickness=0.004)
        if "contact" in ep:
            sc.add_icosphere("/demos/contact", radius=0.012, color=SOURCE_COLOR, position=ep["contact"][0])
        if "trajectory" in ep:
            sc.add_line_segments("/demos/trajectory", polyline_segments(ep["trajectory"][0]), colors=TRAJ_COLOR,
                                 thickness=0.006)
        self.ep = ep  # last: a frame callback sees a complete episode or none
        if not self.show_demo.value:
            self.show_demo.value = True  # its callback hides the scene and shows the demo
        self._show_frame()

    def show_frame(self) -> None:
        with self._draw_lock:
            self._show_frame()

    def _show_frame(self) -> None:
        ep = self.ep
        if ep is None:
            return
        i = self._clamp(self.frame, len(ep["state"]), "Frame")
        if i is None:
            return
        st = ep["state"][i]
        sc = self.ctx.client.scene
        if "point_cloud" in ep:
            pts, _ = subsample(ep["point_cloud"][i][:, :3], None, self.ctx.config.max_points)
            sc.add_point_cloud("/demos/cloud", points=pts.astype(np.float32), colors=(90, 140, 200), point_size=0.006)
        tcp = ep["state"][: i + 1, 9:12]
        if len(tcp) > 1:
            sc.add_line_segments("/demos/tcp_path", polyline_segments(tcp), colors=TCP_COLOR, thickness=0.004)
        else:
            sc.remove_by_name("/demos/tcp_path")
        sc.add_icosphere("/demos/action_tcp", radius=0.008, color=ACTION_COLOR, position=ep["action_tcp"][i])
        self.frame_q = st[:9].astype(np.float64)  # the robot at the demo's joints (the tab's own state untouched)
        self._demo_view()
        grip = float(st[7] + st[8])
        self.details.content = (f"{self._header}  \nframe {i}: gripper {grip * 100:.1f} cm, "
                                f"TCP {np.round(st[9:12], 3).tolist()}")

    def _demo_view(self) -> None:
        """Demo shown: the tab's layers hidden, /demos visible, the robot at the frame's joints; else back."""
        on = bool(self.show_demo.value) and self.ep is not None
        if self._root is not None:
            self._root.visible = on
        self.ctx.view.show_demo(on, getattr(self, "frame_q", None) if on else None)

    # ------------------------------------------------------------------ actions
    def add_to_memory(self):
        if self.store is None:
            self.ctx.error("No dataset", "open a dataset first")
            return None
        e = self._clamp(self.episode, len(self.infos), "Episode")
        if e is None:
            return None
        info, store = self.infos[e], self.store

        def job(report):
            from afford_studio.affordance.commands import add_demo_episode

            report(0.3, f"episode {info['episode']}")
            return add_demo_episode(resources.memory(self.ctx.resources), store, info)

        def done(entry):
            self.last_entry = entry.id
            self.ctx.emit("memory_changed")

        return self.ctx.run_job("Add demo to memory", job, on_done=done, progress=self.progress)

    def write_rrd(self):
        if self.store is None:
            self.ctx.error("No dataset", "open a dataset first")
            return None
        e, store = self._clamp(self.episode, len(self.infos), "Episode"), self.store
        if e is None:
            return None
        out = self.ctx.config.runs_dir / "demos" / f"{store.name.removesuffix('.zarr')}_ep{e:05d}.rrd"

        def job(report):
            from afford_studio.eval.rerun_log_demos import record_demos

            report(0.2, f"episode {e}")
            return record_demos(store, out, episodes=[e])

        def done(rec):
            self.last_rrd = rec.rrd
            self.ctx.notify("Recording written", f"{rec.rrd} (open with `afford-studio replay --file ...`)")

        return self.ctx.run_job("Write demo recording", job, on_done=done, progress=self.progress)
