"""Samples panel, the guidance debugger: N policy samples as TCP paths (FK of the predicted joints), guided and
unguided with the same random draws, at the scene's first state or at any state of a rollout ("Samples here"
on the Rollout tab); a slider over the denoising steps; theta as a sphere around the contact; magenta
markers on the rows guidance acted on; plots of guidance activity per denoising step and of the
TCP-to-contact distance per horizon step, guided vs unguided."""

from __future__ import annotations

import numpy as np

from web_panels import resources
from web_panels.context import TabContext


def samples_view(results: dict, state_label: str, contact, observation: dict | None = None) -> dict:
    """What the samples layer and plots draw, from PredictResults with traces (plain lists: saved in sessions);
    ``observation``: the policy's input, whose latest cloud is drawn with the samples."""
    out = {"tcp": {}, "active_rows": None, "state": state_label, "per_step": {}, "dist_h": {}}
    if observation is not None:
        out["obs_cloud"] = np.asarray(observation["point_cloud"])[0, -1].round(4).tolist()  # (N, 3) the latest frame
    for mode, r in results.items():
        tr = r.trace
        out["tcp"][mode] = tr.tcp.numpy().round(4).tolist()  # (S+1, B, T, 3)
        act = tr.active.numpy()  # (S, B, T)
        out["per_step"][mode] = act.reshape(act.shape[0], -1).sum(1).tolist()  # active rows per denoising step
        d_final = np.linalg.norm(tr.tcp[-1].numpy() - np.asarray(contact, np.float32), axis=-1)  # (B, T)
        out["dist_h"][mode] = d_final.mean(0).round(4).tolist()
        if mode == "guided":
            out["active_rows"] = act.tolist()
    out["identical"] = bool(len(results) == 2 and np.array_equal(results["guided"].action_full.numpy(),
                                                                 results["unguided"].action_full.numpy()))
    return out


class SamplesPanel:
    def __init__(self, ctx: TabContext, panels: dict):
        self.ctx = ctx
        self.panels = panels
        gui = ctx.client.gui
        self.n = gui.add_slider("Samples", 1, 16, 1, 4)
        # 15 cm, the release's stored value, not evaluation's 5 cm (the paper's gate): samples drawn at a
        # static scene start from the ready pose, where few predicted steps come within 5 cm of the contact.
        self.theta = gui.add_slider("Guidance θ (m)", 0.01, 0.5, 0.01, 0.15)
        self.rate = gui.add_slider("Guidance rate g", 0.0, 1.0, 0.05, 0.5)
        self.seed = gui.add_number("Seed", 0, min=0, step=1)
        self.live = gui.add_checkbox("Resample when θ / g change", True)
        self.show_unguided = gui.add_checkbox("Show unguided (blue)", True)
        self.show_guided = gui.add_checkbox("Show guided (green)", True)
        self.draw_button = gui.add_button("Draw samples", icon="wand", hint="at the scene's first state (shortcut: s)")
        self.step = gui.add_slider("Denoising step", 0, 10, 1, 10, disabled=True)
        self.info = gui.add_markdown("*needs a transfer (Memory tab) and a policy checkpoint*")
        self.progress = gui.add_progress_bar(0.0, visible=False, animated=True)
        from viser import uplot

        self.act_plot = gui.add_uplot(
            (np.arange(10, dtype=np.float64), np.zeros(10), np.zeros(10)),
            (uplot.Series(label="denoising step"), uplot.Series(label="guided: rows acted", stroke="rgb(40,180,90)", width=2),
             uplot.Series(label="unguided", stroke="rgb(90,120,255)", width=2, dash=[4, 4])),
            title="guidance activity per denoising step", aspect=2.0,
            scales={"x": {"time": False}})
        self.dist_plot = gui.add_uplot(
            (np.arange(16, dtype=np.float64), np.zeros(16), np.zeros(16)),
            (uplot.Series(label="horizon step"), uplot.Series(label="guided |TCP-c| m", stroke="rgb(40,180,90)", width=2),
             uplot.Series(label="unguided", stroke="rgb(90,120,255)", width=2, dash=[4, 4])),
            title="TCP-to-contact distance per horizon step", aspect=2.0,
            scales={"x": {"time": False}})
        self.draw_button.on_click(lambda _: self.sample())
        self.step.on_update(lambda _: self._show_step())
        self.show_guided.on_update(lambda _: self._show_step())
        self.show_unguided.on_update(lambda _: self._show_step())
        for h in (self.theta, self.rate):
            h.on_update(lambda _: self._params_changed())
        self._last_q = None
        ctx.on("scene_changed", self._cleared)

    def guidance(self):
        from afford_studio.policy.config import GuidanceConfig

        return GuidanceConfig(theta=float(self.theta.value), rate=float(self.rate.value))

    def _params_changed(self) -> None:
        with self.ctx.lock:
            self.ctx.state.session.settings.update(theta=float(self.theta.value), rate=float(self.rate.value))
        if self.live.value and self.ctx.state.samples_view:
            self.sample(observation=self._last_q[0] if self._last_q else None, label=self._last_q[1] if self._last_q else None)
        else:
            self.ctx.changed("samples")

    def _cleared(self) -> None:
        self._last_q = None
        self.info.content = "*needs a transfer (Memory tab) and a policy checkpoint*"

    def sample(self, observation: dict | None = None, label: str | None = None):
        """Draw samples at the scene's first state, or conditioned on ``observation`` (point_cloud (1, n_obs,
        N, 3), state (1, n_obs, S)): what a rollout's controller saw at one of its chunks (Rollout tab,
        "Samples here")."""
        st = self.ctx.state
        if st.scene is None or st.transfer is None:
            self.ctx.error("Nothing to condition on", "load a scene and run a transfer first")
            return None
        if st.session.task is None:
            self.ctx.error("No task", "choose the scene's task on the Scene tab first")
            return None
        task = st.session.task
        scene, tr = st.scene, st.transfer
        label = label or "scene start"
        self._last_q = (observation, label) if observation is not None else None
        n, seed, g = int(self.n.value), int(self.seed.value), self.guidance()

        def job(report):
            from afford_studio.pipelines import observation_from_scene, predict_for_observation

            policy = resources.policy(self.ctx.resources, task)
            obs1 = observation if observation is not None else observation_from_scene(
                scene, policy.cfg.n_points, policy.cfg.n_obs, seed=seed)
            report(0.3, f"sampling {n} x 2 at {label}")
            out = predict_for_observation(policy, obs1, tr.c3d, tr.tau, n_samples=n, guidance=g, seed=seed)
            return out, samples_view(out.results, label, tr.c3d, out.observation)

        def done(out):
            samples, view = out
            steps = len(view["tcp"]["guided"]) - 1
            view["step_shown"] = steps
            with self.ctx.lock:
                st.samples = samples.results
                st.samples_view = view
                st.session.settings.update(theta=g.theta, rate=g.rate, n_samples=n, seed=seed)
                st.session.last_samples = view
                st.dirty = True
            self.step.max = steps
            self.step.value = steps
            self.step.disabled = False
            self.show()

        return self.ctx.run_job("Sampling", job, on_done=done, progress=self.progress)

    def _show_step(self) -> None:
        sv = self.ctx.state.samples_view
        if not sv:
            return
        sv["step_shown"] = int(self.step.value)
        sv["show"] = {"guided": bool(self.show_guided.value), "unguided": bool(self.show_unguided.value)}
        self.show()

    def show(self) -> None:
        """Redraw the samples layer, the plots and the numbers from ``state.samples_view``."""
        sv = self.ctx.state.samples_view
        self.ctx.changed("samples")
        if not sv:
            return
        k = int(sv.get("step_shown", 0))
        S = len(sv["per_step"].get("guided", []))
        x = np.arange(S, dtype=np.float64)
        self.act_plot.data = (x, *(np.asarray(sv["per_step"].get(m, np.zeros(S)), np.float64) for m in ("guided", "unguided")))
        T = len(sv["dist_h"].get("guided", []))
        self.dist_plot.data = (np.arange(T, dtype=np.float64),
                               *(np.asarray(sv["dist_h"].get(m, np.zeros(T)), np.float64) for m in ("guided", "unguided")))
        lines = []
        for mode in ("guided", "unguided"):
            if mode not in sv["per_step"]:
                continue
            per = np.asarray(sv["per_step"][mode])
            acted_steps = int((per[:k] > 0).sum())
            lines.append(f"{mode}: guidance acted on {acted_steps} of the first {k} denoising steps "
                         f"({int(per[:k].sum())} horizon rows) · min final |TCP-c| {min(sv['dist_h'][mode]):.3f} m")
        same = "identical (guidance never acted)" if sv.get("identical") else "different (guidance acted)"
        self.info.content = (f"at **{sv.get('state', '?')}** · step {k}/{S}  \n" + "  \n".join(lines)
                             + f"  \nguided vs unguided final samples: **{same}**")
