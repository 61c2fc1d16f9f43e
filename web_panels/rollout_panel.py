"""Rollout panel: run a SAPIEN rollout with the current (corrected) affordance and a chosen controller,
with progress; show success and opening over time, replay the robot in the 3D view, write the rerun
``.rrd`` and serve rerun's web viewer on 127.0.0.1."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from web_panels.context import TabContext
from web_panels.paths import PathNotAllowed, confined_child, safe_stem


class RolloutPanel:
    def __init__(self, ctx: TabContext, panels: dict):
        self.ctx = ctx
        self.panels = panels
        gui = ctx.client.gui
        self.controller = gui.add_dropdown("Controller", options=("policy checkpoint", "scripted expert (oracle)"))
        self.guidance = gui.add_dropdown("Guidance", options=("default", "on", "off"))
        self.max_steps = gui.add_number("Max control steps", 150, min=10, max=1000, step=10)
        self.run_button = gui.add_button("Run rollout", icon="player-play")
        self.stop_button = gui.add_button("Stop", icon="player-stop", color="red")
        self.progress = gui.add_progress_bar(0.0, visible=False, animated=False)
        self.result = gui.add_markdown("*no rollout yet*")
        self.replay = gui.add_slider("Replay step", 0, 1, 1, 0, disabled=True)
        self.viewer_button = gui.add_button("Open in rerun web viewer", icon="external-link", disabled=True)
        self.viewer_link = gui.add_markdown("")
        self._stop = False
        self._viewer = None
        self.run_button.on_click(lambda _: self.run())
        self.stop_button.on_click(lambda _: setattr(self, "_stop", True))
        self.replay.on_update(lambda _: self._replay())
        self.viewer_button.on_click(lambda _: self.open_viewer())
        ctx.on("closing", self._close_viewer)

    def spec(self):
        from afford_studio.eval.episode import EpisodeSpec

        st = self.ctx.state
        if st.scene is None:
            raise ValueError("load or capture a simulator scene first")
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

        def job(report):
            def on_step(u):
                if u.max_steps:
                    report(u.step / u.max_steps, f"{u.phase} step {u.step}/{u.max_steps} · opening {u.opening:.3f}")

            with self.ctx.resources.sim_lock:
                return run_episode(spec, source, opts, progress=on_step, should_stop=lambda: self._stop)

        return self.ctx.run_job("Rollout", job, on_done=self._show, progress=self.progress)

    def _show(self, res) -> None:
        with self.ctx.lock:
            self.ctx.state.rollout = res
            self.ctx.state.session.last_rollout = {k: v for k, v in res.to_dict().items() if k != "spec"}
            self.ctx.state.dirty = True
        unit = "rad" if res.spec.task == "OpenDoor" else "m"
        curve = _sparkline(res.opening)
        self.result.content = (f"**{'SUCCESS' if res.success else 'failure'}** after {res.steps} steps · "
                               f"max opening {res.max_opening:.3f} {unit} · grasped {res.ever_grasped} · "
                               f"guided chunks {res.guidance_chunks}/{res.n_chunks}  \nopening over time `{curve}`"
                               + (f"  \nerror: {res.error.splitlines()[-1]}" if res.error else ""))
        if res.joints:
            self.replay.max = len(res.joints) - 1
            self.replay.value = len(res.joints) - 1
            self.replay.disabled = False
            self._replay()
        self.viewer_button.disabled = not (res.rrd or "")

    def _replay(self) -> None:
        res = self.ctx.state.rollout
        if res is None or not res.joints:
            return
        k = min(int(self.replay.value), len(res.joints) - 1)
        self.panels["scene"].set_robot(np.asarray(res.joints[k]))
        if res.tcp:
            tcp = np.asarray(res.tcp[: k + 1], dtype=np.float32)
            if len(tcp) > 1:
                self.ctx.client.scene.add_line_segments("/rollout/tcp", np.stack([tcp[:-1], tcp[1:]], 1),
                                                        colors=(30, 30, 30), thickness=0.003)

    def open_viewer(self) -> None:
        from afford_studio.eval.rerun_log import RerunWebViewer

        res = self.ctx.state.rollout
        if res is None or not res.rrd:
            return
        self._close_viewer()
        try:
            self._viewer = RerunWebViewer(res.rrd, bind="127.0.0.1")
            url = self._viewer.start()
        except Exception as exc:
            self.ctx.error("rerun viewer failed", exc)
            return
        self.viewer_link.content = f"[open the recording in rerun]({url})  \n`{res.rrd}`"

    def _close_viewer(self) -> None:
        if self._viewer is not None:
            self._viewer.stop()
            self._viewer = None


def st_name(ctx: TabContext) -> str:
    return ctx.state.session.name


def recording_path(ctx: TabContext) -> Path:
    """``<workspace>/runs/<session name>-<time>.rrd``; the session name comes from a file, so it is made a
    plain file name and the result confined to runs/ (``PathNotAllowed`` otherwise)."""
    runs = ctx.config.runs_dir
    runs.mkdir(parents=True, exist_ok=True)
    return confined_child(runs, f"{safe_stem(st_name(ctx))}-{time.strftime('%Y%m%d-%H%M%S')}.rrd")


def _sparkline(values, width: int = 40) -> str:
    if not values:
        return ""
    v = np.asarray(values, dtype=np.float64)
    idx = np.linspace(0, len(v) - 1, min(width, len(v))).astype(int)
    v = v[idx]
    lo, hi = float(v.min()), float(v.max())
    bars = "▁▂▃▄▅▆▇█"
    return "".join(bars[int((x - lo) / (hi - lo + 1e-12) * (len(bars) - 1))] for x in v)
