"""Rollout panel: run a SAPIEN rollout with the current (corrected) affordance; the robot moves in the 3D view
while it runs (a few frames per second, from ``run_episode``'s ``progress(StepUpdate)``), the opening is
plotted over time, each result links to its own ``.rrd``; scrub the replay and draw policy samples at that
state ("Samples here"); per chunk, whether guidance acted and how near the chunk came to the contact."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from web_panels.context import TabContext
from web_panels.paths import PathNotAllowed, confined_child, safe_stem


def rollout_view(res) -> dict:
    """What the rollout layer, plot and table show, from an EpisodeResult (plain lists: saved in sessions)."""
    d = {k: v for k, v in res.to_dict().items() if k != "spec"}
    d.update(task=res.spec.task, opening=list(map(float, res.opening)), joints=[list(map(float, q)) for q in res.joints],
             tcp=[list(map(float, p)) for p in res.tcp], chunks=[c.to_dict() for c in res.chunks])
    return d


class RolloutPanel:
    def __init__(self, ctx: TabContext, panels: dict):
        from viser import uplot

        from afford_studio.eval.runner import DEFAULT_MAX_STEPS

        self.ctx = ctx
        self.panels = panels
        self.default_steps = DEFAULT_MAX_STEPS
        gui = ctx.client.gui
        self.controller = ctx.dropdown("Controller", options=("policy checkpoint", "scripted expert (oracle)"))
        self.guidance = ctx.dropdown("Guidance", options=("default", "on", "off"))
        self.max_steps = gui.add_number("Max control steps", self._task_steps(), min=10, max=1000, step=10,
                                        hint="defaults to the task's own limit")
        self.run_button = gui.add_button("Run rollout", icon="player-play", hint="shortcut: p")
        self.stop_button = gui.add_button("Stop", icon="player-stop", color="red")
        self.progress = gui.add_progress_bar(0.0, visible=False, animated=False)
        self.result = gui.add_markdown("*no rollout yet*")
        self.plot = gui.add_uplot((np.zeros(1), np.zeros(1)),
                                  (uplot.Series(label="control step"), uplot.Series(label="opening", stroke="rgb(220,30,60)", width=2)),
                                  title="opening over time", aspect=2.2, scales={"x": {"time": False}})
        self.replay = gui.add_slider("Replay step", 0, 1, 1, 0, disabled=True)
        self.here_button = gui.add_button("Samples here", icon="wand", disabled=True,
                                          hint="policy samples with the robot at this replay step (Samples tab)")
        self.chunks = gui.add_markdown("")
        self.viewer_button = gui.add_button("Open in rerun web viewer", icon="external-link", disabled=True)
        self.viewer_link = gui.add_markdown("")
        self._stop = False
        self._viewer = None
        self.run_button.on_click(lambda _: self.run())
        self.stop_button.on_click(lambda _: setattr(self, "_stop", True))
        self.replay.on_update(lambda _: self._replay())
        self.here_button.on_click(lambda _: self.samples_here())
        self.viewer_button.on_click(lambda _: self.open_viewer())
        ctx.on("closing", self._close_viewer)
        ctx.on("scene_changed", self._cleared)
        ctx.on("task_changed", lambda: setattr(self.max_steps, "value", self._task_steps()))

    def _task_steps(self) -> int:
        return int(self.default_steps.get(self.ctx.state.session.task or "", 300))

    def _cleared(self) -> None:
        self._close_viewer()
        self.max_steps.value = self._task_steps()
        self.show(None)

    def spec(self):
        from afford_studio.eval.episode import EpisodeSpec

        st = self.ctx.state
        if st.scene is None:
            raise ValueError("load or capture a simulator scene first")
        if st.session.task is None:
            raise ValueError("choose the scene's task on the Scene tab first")
        m = st.scene.meta
        if "category" not in m or "seed" not in m:
            raise ValueError("this scene was not captured from the simulator (no category/seed in meta.json)")
        tr = st.transfer
        given = tr is not None
        return EpisodeSpec(task=st.session.task, category=str(m["category"]), instance=int(m["seed"]),
                           split=str(m.get("split", "custom")), level=str(m.get("level", "easy")),
                           seed=int(m.get("noise_seed", 0)), part=m.get("part"),
                           affordance="given" if given else "transfer",
                           contact=tuple(map(float, tr.c3d)) if given else None,
                           trajectory=tuple(tuple(map(float, w)) for w in tr.tau) if given else None,
                           max_steps=int(self.max_steps.value))

    def run(self):
        from afford_studio.eval.episode import PolicySource, RunOptions
        from afford_studio.eval.runner import run_episode

        try:
            spec = self.spec()
        except ValueError as exc:
            self.ctx.error("Cannot start a rollout", exc)
            return None
        if self.controller.value.startswith("policy"):
            ckpt = self.ctx.config.checkpoints_dir / spec.task
            if not ckpt.exists():
                self.ctx.error("No policy checkpoint", f"{ckpt} is missing; choose the scripted expert or train one")
                return None
            source = PolicySource(kind="checkpoint", path=str(ckpt), guidance=self.guidance.value)
        else:
            source = PolicySource(kind="oracle")
        try:
            rrd = recording_path(self.ctx)
        except PathNotAllowed as exc:
            self.ctx.error("Cannot start a rollout", exc)
            return None
        opts = RunOptions(memory=str(self.ctx.config.memory_dir), rrd=str(rrd))
        self._stop = False
        self._close_viewer()
        live = {"tcp": [], "opening": [], "chunks": [], "steps": []}
        with self.ctx.lock:
            self.ctx.state.live = live
            self.ctx.state.rollout_view = None
        self.show(None)
        self.started = time.perf_counter()
        self.first_frame_s = None
        period = 1.0 / max(self.ctx.config.live_fps, 0.1)
        last = [0.0]

        def job(report):
            def on_step(u):
                if u.max_steps:
                    report(u.step / u.max_steps, f"{u.phase} step {u.step}/{u.max_steps} · opening {u.opening:.3f}")
                if u.phase != "rollout" or u.q is None:
                    return
                live["steps"].append(u.step)
                live["opening"].append(float(u.opening))
                if u.tcp is not None:
                    live["tcp"].append(np.asarray(u.tcp, float).reshape(-1)[:3].tolist())
                if u.chunk is not None:
                    live["chunks"].append(u.chunk.to_dict())
                now = time.perf_counter()
                if now - last[0] >= period:  # a few frames per second
                    last[0] = now
                    if self.first_frame_s is None:
                        self.first_frame_s = now - self.started
                    self._live_frame(u.q, live)

            with self.ctx.resources.sim_lock:
                return run_episode(spec, source, opts, progress=on_step, should_stop=lambda: self._stop)

        return self.ctx.run_job("Rollout", job, on_done=self._done, progress=self.progress)

    def _live_frame(self, q, live) -> None:
        with self.ctx.lock:
            self.ctx.state.robot_q = [float(x) for x in np.asarray(q).reshape(-1)]
        self.ctx.changed("robot", "rollout")
        self.live_frames = getattr(self, "live_frames", 0) + 1
        self.plot.data = (np.asarray(live["steps"], np.float64), np.asarray(live["opening"], np.float64))
        self.result.content = f"*running*: step {live['steps'][-1]} · opening {live['opening'][-1]:.3f}"

    def _done(self, res) -> None:
        view = rollout_view(res)
        with self.ctx.lock:
            st = self.ctx.state
            st.live = None
            st.rollout_view = view
            st.session.last_rollout = view
            st.replay_k = len(view["joints"]) - 1 if view["joints"] else None
            st.dirty = True
        self.show(view)
        with self.ctx.lock:  # last: whoever waits for the result finds the panel already showing it
            self.ctx.state.rollout = res

    def show(self, view: dict | None) -> None:
        """Result text, plot, chunk table and replay slider from a rollout view (None: nothing yet)."""
        if view is None:
            self.result.content = "*no rollout yet*"
            self.plot.data = (np.zeros(1), np.zeros(1))
            self.replay.disabled = True
            self.here_button.disabled = True
            self.viewer_button.disabled = True
            self.viewer_link.content = ""
            self.chunks.content = ""
            self.ctx.changed("rollout")
            return
        unit = "rad" if view.get("task") == "OpenDoor" else "m"
        op = view.get("opening") or [0.0]
        self.result.content = (f"**{'SUCCESS' if view['success'] else 'failure'}** after {view['steps']} steps · "
                               f"max opening {max(op):.3f} {unit} · grasped {view['ever_grasped']} · "
                               f"guided chunks {view['guidance_chunks']}/{view['n_chunks']}"
                               + (f"  \nerror: {view['error'].splitlines()[-1]}" if view.get("error") else ""))
        self.plot.data = (np.arange(len(op), dtype=np.float64), np.asarray(op, np.float64))
        rows = [f"| {c['step']} | {'yes' if c['guidance_active'] else 'no'} | {c.get('guided_iterations', 0)} | "
                f"{c['min_contact_dist']:.3f} |" if c.get("min_contact_dist") is not None else
                f"| {c['step']} | {'yes' if c['guidance_active'] else 'no'} | {c.get('guided_iterations', 0)} | - |"
                for c in view.get("chunks", [])]
        if rows:
            self.chunks.content = ("per chunk: did guidance act, and how near the predicted TCP came to c\n\n"
                                   "| step | guided | iterations | min dist (m) |\n|---|---|---|---|\n" + "\n".join(rows[:40])
                                   + (f"\n\n… {len(rows) - 40} more" if len(rows) > 40 else ""))
        else:
            self.chunks.content = ""
        if view.get("joints"):
            n = len(view["joints"]) - 1
            self.replay.max = max(n, 1)
            self.replay.value = min(self.ctx.state.replay_k if self.ctx.state.replay_k is not None else n, n)
            self.replay.disabled = False
            self.here_button.disabled = False
            self._replay()
        rrd = view.get("rrd") or ""
        self.viewer_button.disabled = not rrd
        self.viewer_link.content = f"recording of this rollout: `{rrd}`" if rrd else ""
        self.ctx.changed("rollout")

    def _replay(self) -> None:
        rv = self.ctx.state.rollout_view
        if not rv or not rv.get("joints") or self.ctx.state.live is not None:
            return
        k = min(int(self.replay.value), len(rv["joints"]) - 1)
        with self.ctx.lock:
            self.ctx.state.replay_k = k
            self.ctx.state.robot_q = rv["joints"][k]
        self.ctx.changed("robot", "rollout")

    def samples_here(self):
        rv = self.ctx.state.rollout_view
        if not rv or not rv.get("joints"):
            self.ctx.error("No rollout", "run a rollout first")
            return None
        k = min(int(self.replay.value), len(rv["joints"]) - 1)
        return self.panels["samples"].sample(qpos=rv["joints"][k], label=f"rollout step {k}")

    def open_viewer(self) -> None:
        from afford_studio.eval.rerun_log import RerunWebViewer

        rv = self.ctx.state.rollout_view
        if not rv or not rv.get("rrd"):
            return
        self._close_viewer()
        try:
            self._viewer = RerunWebViewer(rv["rrd"], bind="127.0.0.1")
            url = self._viewer.start()
        except Exception as exc:
            self.ctx.error("rerun viewer failed", exc)
            return
        self.viewer_link.content = f"[open this rollout's recording in rerun]({url})  \n`{rv['rrd']}`"

    def _close_viewer(self) -> None:
        if self._viewer is not None:
            self._viewer.stop()
            self._viewer = None


def recording_path(ctx: TabContext) -> Path:
    """``<workspace>/runs/<session name>-<time>.rrd``; the session name comes from a file, so it is made a
    plain file name and the result confined to runs/ (``PathNotAllowed`` otherwise)."""
    runs = ctx.config.runs_dir
    runs.mkdir(parents=True, exist_ok=True)
    return confined_child(runs, f"{safe_stem(ctx.state.session.name)}-{time.strftime('%Y%m%d-%H%M%S')}.rrd")
