"""Demos panel: browse a demonstration dataset (a zarr replay store, ours or a DP / DP3 one) episode by
episode. Scrub a frame slider to see the stored point cloud, the robot at the stored joint positions, the
TCP path so far, the path the actions command, the demonstrated contact and trajectory, and the gripper;
add the episode to the affordance memory, or write it as a rerun recording (``dataset view``).

A demo is drawn under its own scene node ``/demos`` with the tab's scene hidden meanwhile ("Show the demo"
toggle; the robot then shows the demo's joints and the tab's own state is left as it was). The sliders are
bounded by the store's episodes and the episode's frames; a value past them (a client may send any) is
clamped back with a message. A workspace without a store says how to make one.

Predictions vs the demonstration: pick a policy checkpoint of the workspace and press **Predict chunks**;
the policy runs on the episode's own observations at every chunk start (one call of
``afford_studio.pipelines.predict_episode``, the call ``dataset view --policy`` makes) and the view draws, at
the frame's chunk, the recorded actions' TCP path (violet), the unguided chunk (blue, wide) and the guided one
(green, thin) with magenta rings on the rows guidance acted on, and every chunk of the episode as a thin
"worm" of paths over time; a plot holds the recorded action dimension over the episode beside what each chunk
predicted for those steps, another the per-chunk error. The **Chunk** slider scrubs chunk by chunk.

Opening a store resolves every entry under it (``data/``, ``meta/``, ``scenes/`` and their files, symlinks
followed) and refuses one that lands outside the allowed folders before anything is read; the tab keeps
what it showed."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np

from web_panels import resources
from web_panels.context import TabContext
from web_panels.draw import (ACTIVE_COLOR, GUIDED_COLOR, SOURCE_COLOR, TRAJ_COLOR, UNGUIDED_COLOR, polyline_segments,
                             subsample)
from web_panels.paths import check_tree_inside, resolve_inside

ACTION_COLOR = (180, 80, 255)
TCP_COLOR = (120, 120, 120)
WORM_COLOR = (150, 200, 160)  # every chunk's predicted TCP path, thin and pale under the chunk shown
PRED_STYLE = {"recorded": (0.005, ACTION_COLOR), "unguided": (0.009, UNGUIDED_COLOR), "guided": (0.0035, GUIDED_COLOR)}
NO_CHECKPOINT = "(no checkpoint found)"
DEMO_VIEW_DIRECTION = (0.25, -1.0, 0.7)  # the predictions view's camera, from the paths: the robot's right side


def value_range(*series) -> list[float]:
    """A y range holding every finite value of the series, with a margin (uPlot's own autoscale turns NaN,
    which the plots use for steps without a value, into an empty chart)."""
    v = np.concatenate([np.asarray(a, np.float64).ravel() for a in series])
    v = v[np.isfinite(v)]
    if not len(v):
        return [-1.0, 1.0]
    lo, hi = float(v.min()), float(v.max())
    pad = max(0.08 * (hi - lo), 1e-3)
    return [lo - pad, hi + pad]


def find_checkpoints(roots: list[Path], limit: int = 50) -> list[Path]:
    """Policy checkpoints (folders holding ``policy.safetensors``) under the roots' ``checkpoints/`` and
    ``runs/`` folders, sorted by path."""
    found: set[Path] = set()
    for root in roots:
        for sub in ("checkpoints", "runs"):
            d = Path(root) / sub
            if not d.is_dir():
                continue
            for f in d.rglob("policy.safetensors"):
                if not any(part.startswith(".") for part in f.relative_to(d).parts):
                    found.add(f.parent)
                if len(found) >= limit:
                    break
    return sorted(found)[:limit]


def prediction_text(preds, c) -> str:
    """The predictions line for chunk ``c`` of ``preds`` (``afford_studio.pipelines.EpisodePredictions``)."""
    n = preds.chunks.index(c)
    errs = " · ".join(f"{k} {c.error[k]:.4f}" for k in preds.kinds)
    line = (f"chunk **{n + 1}/{len(preds.chunks)}** (steps {int(c.steps[0])}-{int(c.steps[-1])}): mean action "
            f"error to the recorded actions {errs}")
    if c.active_rows is not None:
        r = int(np.asarray(c.active_rows).sum())
        line += (f"  \nguidance acted on {r} of the chunk's {len(c.steps)} rows (magenta rings)" if r else
                 "  \nguidance did not act on this chunk's rows" + (" (it acted elsewhere in the horizon)"
                                                                     if c.guidance_active else ""))
    return line


def no_store_hint(workspace: Path) -> str:
    """What the tab says on a workspace without a demonstration store: how to make one."""
    return ("*no demonstration store (`*.zarr`) in this workspace yet.* Record a few scripted-expert demos with  \n"
            f"`afford-studio collect --task OpenDoor --episodes 3 --out {Path(workspace) / 'demos' / 'opendoor.zarr'}`  \n"
            "then type its path above and press Open dataset (`afford-studio prepare --workspace W` writes "
            "three of them to `W/demos/opendoor.zarr`).")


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
        from viser import uplot

        gui.add_markdown("---\n**Predictions vs the demonstration**")
        ckpts = [self._rel(p) for p in find_checkpoints(ctx.config.roots)]
        self.checkpoint = ctx.dropdown("Policy checkpoint", options=tuple(ckpts) or (NO_CHECKPOINT,))
        self.predict_button = gui.add_button("Predict chunks", icon="chart-dots", disabled=True,
                                             hint="run the policy at every chunk start of the episode")
        self.pred_progress = gui.add_progress_bar(0.0, visible=False, animated=True)
        self.chunk = gui.add_slider("Chunk", 0, 1, 1, 0, disabled=True)
        self.show_worm = gui.add_checkbox("Show every chunk (worm)", True)
        self.action_dim = gui.add_slider("Action dimension (plot)", 0, 8, 1, 0)
        self.pred_info = gui.add_markdown("")
        self.pred_plot = gui.add_uplot(
            (np.arange(2, dtype=np.float64), np.zeros(2), np.full(2, np.nan), np.full(2, np.nan), np.full(2, np.nan)),
            (uplot.Series(label="step"), uplot.Series(label="recorded", stroke="rgb(180,80,255)", width=2),
             uplot.Series(label="unguided", stroke="rgb(90,120,255)", width=2),
             uplot.Series(label="guided", stroke="rgb(40,180,90)", width=2),
             uplot.Series(label="frame", stroke="rgb(20,20,20)", width=0,
                          points={"show": True, "size": 9, "fill": "rgb(20,20,20)"})),
            title="action: recorded vs predicted chunks", aspect=2.0, scales={"x": {"time": False}},
            axes=({"label": "episode step"}, {"label": "action", "size": 52}), cursor={"show": True, "x": True, "y": False})
        self.err_plot = gui.add_uplot(
            (np.arange(2, dtype=np.float64), np.zeros(2), np.full(2, np.nan)),
            (uplot.Series(label="chunk start"), uplot.Series(label="unguided error", stroke="rgb(90,120,255)", width=2),
             uplot.Series(label="guided error", stroke="rgb(40,180,90)", width=2)),
            title="per-chunk error to the recorded actions", aspect=2.4, scales={"x": {"time": False}},
            axes=({"label": "chunk start step"}, {"label": "mean L2", "size": 52}), cursor={"show": True, "x": True, "y": False})
        self.preds = None  # EpisodePredictions of the shown store / episode
        self.preds_for: tuple | None = None  # (store, episode) they belong to
        self.pred_nodes: dict[str, object] = {}  # the predictions layer's scene nodes drawn now: name -> handle
        self.predict_button.on_click(lambda _: self.predict())
        self.chunk.on_update(lambda _: self._chunk_moved())
        self.show_worm.on_update(lambda _: self.show_frame())
        self.action_dim.on_update(lambda _: self._plot_predictions())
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

        roots = self.ctx.config.roots

        def job(report):
            check_tree_inside(path, roots)  # a data/, meta/ or scenes/ linked outside: refused before any read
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
            self.predict_button.disabled = self.checkpoint.value == NO_CHECKPOINT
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
        if self.preds_for != (self.store, e):
            self._clear_predictions()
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
        self._draw_predictions(i)
        self._demo_view()
        grip = float(st[7] + st[8])
        self.details.content = (f"{self._header}  \nframe {i}: gripper {grip * 100:.1f} cm, "
                                f"TCP {np.round(st[9:12], 3).tolist()}")

    # ------------------------------------------------------------------ predictions vs the demonstration
    def _rel(self, p: Path) -> str:
        try:
            return str(Path(p).relative_to(self.ctx.config.workspace))
        except ValueError:
            return str(p)

    def predict(self):
        """Run the chosen checkpoint on the shown episode at every chunk start (a background job with its
        own progress bar; ``pipelines.predict_episode``, the call ``dataset view --policy`` makes)."""
        if self.store is None or self.ep is None or self._shown is None:
            self.ctx.error("No dataset", "open a dataset and pick an episode first")
            return None
        if self.checkpoint.value == NO_CHECKPOINT:
            self.ctx.error("No policy checkpoint", "none under the workspace's checkpoints/ or runs/ "
                           "(`afford-studio train` or `afford-studio prepare` puts one there)")
            return None
        try:
            ckpt = resolve_inside(self.checkpoint.value, self.ctx.config.roots)
        except Exception as exc:
            self.ctx.error("Cannot load the checkpoint", exc)
            return None
        store, e = self.store, int(self._shown)

        def job(report):
            from afford_studio.eval.controllers import load_checkpoint
            from afford_studio.pipelines import predict_episode

            report(0.02, f"loading {ckpt.name}")  # as the rollouts load it (a routed checkpoint's members too)
            policy = self.ctx.resources.get(f"policy@{ckpt}", lambda: load_checkpoint(str(ckpt), "cpu"))
            return predict_episode(policy, store, e, progress=lambda f, text: report(0.05 + 0.95 * f, text))

        def done(preds) -> None:
            with self._draw_lock:
                if (self.store, self._shown) != (store, e):
                    return  # the tab moved on to another episode meanwhile: these belong to none shown
                self.preds, self.preds_for = preds, (store, e)
                n = len(preds.chunks)
                self.chunk.max = max(1, n - 1)
                self.chunk.disabled = n == 1
                self.action_dim.max = max(1, preds.chunks[0].recorded.shape[1] - 1)
                self._show_frame()
                paths = [np.asarray(ch.recorded_tcp) for ch in preds.chunks if ch.recorded_tcp is not None]
                if paths:  # the camera onto the episode's recorded paths, from the side and above (the arm
                    # stands between the scene camera and the object)
                    self.ctx.view.frame_points(np.concatenate(paths), margin=2.4, direction=DEMO_VIEW_DIRECTION)

        return self.ctx.run_job("Predict chunks", job, on_done=done, progress=self.pred_progress)

    def _clear_predictions(self) -> None:
        self.preds, self.preds_for = None, None
        self.chunk.disabled = True
        self.pred_info.content = ""
        for h in self.pred_nodes.values():
            h.remove()
        self.pred_nodes = {}

    def _chunk_moved(self) -> None:
        """The Chunk slider: the frame slider jumps to that chunk's start (whose callback redraws)."""
        preds = self.preds
        if preds is None or self.ep is None:
            return
        n = min(max(int(self.chunk.value), 0), len(preds.chunks) - 1)
        if preds.chunk_at(int(self.frame.value)) is preds.chunks[n]:
            return  # the frame is inside that chunk already (the frame slider moved the chunk slider)
        self.frame.value = preds.chunks[n].start

    def _draw_predictions(self, i: int) -> None:
        """The predictions layer at frame ``i`` (nothing when there are none for the shown episode)."""
        preds = self.preds
        if preds is None or self.preds_for != (self.store, self._shown):
            return
        c = preds.chunk_at(i)
        if c is None:
            return
        sc = self.ctx.client.scene
        drawn: dict[str, object] = {}
        if c.recorded_tcp is not None and len(c.recorded_tcp) > 1:
            for kind, path in (("recorded", c.recorded_tcp), *((k, c.tcp[k]) for k in preds.kinds)):
                width, color = PRED_STYLE[kind]
                lift = np.array([0.0, 0.0, 0.002]) if kind == "guided" else 0.0  # both visible where they overlap
                drawn[f"/demos/pred/{kind}"] = sc.add_line_segments(
                    f"/demos/pred/{kind}", polyline_segments(np.asarray(path) + lift), colors=color, thickness=width)
            if "guided" in preds.kinds and c.active_rows is not None and np.any(c.active_rows):
                from web_panels.view import path_rings

                rings = path_rings(np.asarray(c.tcp["guided"])[None] + [0.0, 0.0, 0.002], np.asarray(c.active_rows)[None])
                drawn["/demos/pred/rings"] = sc.add_line_segments("/demos/pred/rings", rings, colors=ACTIVE_COLOR,
                                                                  thickness=0.0015)
            if self.show_worm.value:
                kind = "guided" if "guided" in preds.kinds else "unguided"
                segs = [polyline_segments(ch.tcp[kind]) for ch in preds.chunks if len(ch.tcp[kind]) > 1]
                if segs:
                    drawn["/demos/pred/worm"] = sc.add_line_segments("/demos/pred/worm", np.concatenate(segs),
                                                                     colors=WORM_COLOR, thickness=0.002)
        for name in set(self.pred_nodes) - set(drawn):
            self.pred_nodes[name].remove()
        self.pred_nodes = drawn
        n = preds.chunks.index(c)
        if int(self.chunk.value) != n and not self.chunk.disabled:
            self.chunk.value = n  # its callback finds the frame inside the chunk and only redraws
        self.pred_info.content = prediction_text(preds, c)
        self._plot_predictions(i)

    def _plot_predictions(self, i: int | None = None) -> None:
        """The action plot (recorded dimension j over the episode beside each chunk's prediction for the same
        steps, a dot at the frame) and the per-chunk error plot."""
        preds, ep = self.preds, self.ep
        if preds is None or ep is None:
            return
        i = int(self.frame.value) if i is None else i
        A = preds.chunks[0].recorded.shape[1]
        j = min(max(int(self.action_dim.value), 0), A - 1)
        rec = np.asarray(ep["action"], np.float64)[:, j]
        L = len(rec)
        series = {}
        for kind in ("unguided", "guided"):
            y = np.full(L, np.nan)
            if kind in preds.kinds:
                for ch in preds.chunks:
                    y[ch.steps] = ch.predicted[kind][:, j]
            series[kind] = y
        mark = np.full(L, np.nan)
        mark[min(max(i, 0), L - 1)] = rec[min(max(i, 0), L - 1)]
        x = np.arange(L, dtype=np.float64)
        if L < 2:
            x, rec, mark = np.array([0.0, 1.0]), np.repeat(rec, 2), np.repeat(mark, 2)
            series = {k: np.repeat(v, 2) for k, v in series.items()}
        try:
            self.pred_plot.data = (x, rec, series["unguided"], series["guided"], mark)
            # both ranges from the data: the browser keeps the x range of the first data it drew (the placeholder)
            scales = {"x": {"time": False, "range": [float(x[0]), float(x[-1])]},
                      "y": {"range": value_range(rec, series["unguided"], series["guided"])}}
            if self.pred_plot.scales != scales:
                self.pred_plot.scales = scales
            starts = np.array([ch.start for ch in preds.chunks], np.float64)
            errs = [np.array([ch.error.get(k, np.nan) for ch in preds.chunks], np.float64) for k in ("unguided", "guided")]
            if len(starts) < 2:
                starts, errs = np.array([starts[0], starts[0] + 1]), [np.repeat(e, 2) for e in errs]
            self.err_plot.data = (starts, *errs)
            scales = {"x": {"time": False, "range": [float(starts[0]), float(max(starts[-1], starts[0] + 1))]},
                      "y": {"range": [0.0, value_range(*errs)[1]]}}
            if self.err_plot.scales != scales:
                self.err_plot.scales = scales
        except Exception:  # the tab is gone
            pass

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
