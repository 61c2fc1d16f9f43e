"""Samples panel, the guidance debugger: N policy samples as TCP paths (FK of the predicted joints), guided and
unguided with the same random draws, at the scene's first state or at any state of a rollout ("Samples here"
on the Rollout tab); a slider over the denoising steps; theta as a sphere around the contact; magenta rings
on the guided path's rows guidance acted on (their own toggle); unguided paths wide and under, guided ones
thin and on top, so both show where they overlap; plots of guidance activity per denoising step and of the
TCP-to-contact distance per horizon step, guided vs unguided.

Speed: the two modes run side by side on the studio's compute threads (one torch thread each), and the
scene-start observation (a farthest-point sample of the scene cloud) is computed once per scene and seed."""

from __future__ import annotations

import numpy as np

from web_panels import resources
from web_panels.context import TabContext
from web_panels.inputs import MAX_SEED, InputError, parse_int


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
    both = len(results) == 2
    out["identical"] = bool(both and np.array_equal(results["guided"].action_full.numpy(),
                                                    results["unguided"].action_full.numpy()))
    if both:  # how far apart the final paths are, in metres (the "different" line says it)
        out["max_diff_m"] = round(float(np.abs(results["guided"].trace.tcp[-1].numpy()
                                               - results["unguided"].trace.tcp[-1].numpy()).max()), 6)
    return out


def difference_text(sv: dict, rate: float | None) -> str:
    """The guided-vs-unguided line, true for every case: identical; g = 0 (the guided sampler then only
    rescales its noise to the guidance radius, no pull toward the contact); or guidance acting."""
    diff = sv.get("max_diff_m")
    mm = f"{1000 * diff:.1f} mm" if diff is not None else "?"
    act = np.asarray(sv.get("active_rows") if sv.get("active_rows") is not None else [], bool)
    rows = int(act.any(0).sum()) if act.ndim == 3 else 0  # horizon rows of all samples, over every step
    if sv.get("identical"):
        return "identical (guidance never acted: no predicted TCP came within θ of the contact)"
    if rate is not None and float(rate) == 0.0:
        return (f"g = 0: no pull toward the contact; the guided sampler only rescales its noise where its gate "
                f"is open ({rows} rows), so the paths differ by up to {mm}")
    if rows == 0:
        return f"different by up to {mm} without any guided row (numerical)"
    return f"different: guidance acted on {rows} row{'s' if rows != 1 else ''}; the final paths differ by up to {mm}"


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
        self.seed = gui.add_text("Seed", "0", hint=f"a whole number, 0 to {MAX_SEED}: the same seed draws the same noise")
        self.live = gui.add_checkbox("Resample when θ / g change", True)
        self.show_unguided = gui.add_checkbox("Show unguided (blue, wide)", True)
        self.show_guided = gui.add_checkbox("Show guided (green, thin)", True)
        self.show_rings = gui.add_checkbox("Show guidance rings (magenta)", True,
                                           hint="rings on the guided paths' rows guidance acted on")
        self.draw_button = gui.add_button("Draw samples", icon="wand", hint="at the scene's first state (shortcut: s)")
        self.mode_progress = {m: gui.add_progress_bar(0.0, visible=False, animated=True, color=c)
                              for m, c in (("unguided", "blue"), ("guided", "green"))}
        self.step = gui.add_slider("Denoising step", 0, 10, 1, 10, disabled=True)
        self.info = gui.add_markdown(self._needs())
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
        self.show_rings.on_update(lambda _: ctx.view.set_visible("rings", bool(self.show_rings.value)))
        for h in (self.theta, self.rate):
            h.on_update(lambda _: self._params_changed())
        self._last_q = None
        self._obs_cache: tuple | None = None  # (scene, (n points, n_obs, seed), observation)
        ctx.on("scene_changed", self._cleared)
        ctx.on("transfer_changed", self._refresh_needs)
        ctx.on("task_changed", self._refresh_needs)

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

    def _needs(self) -> str:
        """What drawing samples still needs, or that it is ready (a transfer and the task's checkpoint)."""
        st = self.ctx.state
        missing = []
        if st.scene is None:
            missing.append("a scene (Scene tab)")
        if st.transfer is None:
            missing.append("a transfer (Memory tab: Retrieve)")
        task = st.session.task
        if task is None:
            missing.append("the scene's task (Scene tab)")
        elif not resources.checkpoint_dir(self.ctx.resources, task).exists():
            missing.append(f"a policy checkpoint for {task} (`afford-studio train` or `afford-studio prepare`)")
        if missing:
            return "*needs " + ", ".join(missing) + "*"
        return f"*ready: press Draw samples (or s) to sample the {task} policy at the scene's start*"

    def _refresh_needs(self) -> None:
        if not self.ctx.state.samples_view:
            self.info.content = self._needs()

    def _cleared(self) -> None:
        self._last_q = None
        self._obs_cache = None
        self.info.content = self._needs()

    def scene_observation(self, policy, scene, seed: int) -> dict:
        """The policy's observation of the scene's first frame (``input_points`` points: what the policy takes
        and crops itself, as in a rollout), computed once per scene and seed."""
        from afford_studio.pipelines import observation_from_scene

        key = (int(policy.cfg.input_points), int(policy.cfg.n_obs), int(seed))
        cache = self._obs_cache
        if cache is not None and cache[0] is scene and cache[1] == key:
            return cache[2]
        obs = observation_from_scene(scene, policy.cfg.input_points, policy.cfg.n_obs, seed=seed)
        self._obs_cache = (scene, key, obs)
        return obs

    def sample(self, observation: dict | None = None, label: str | None = None):
        """Draw samples at the scene's first state, or conditioned on ``observation`` (point_cloud (1, n_obs,
        N, 3), state (1, n_obs, S)): what a rollout's controller saw at one of its chunks (Rollout tab,
        "Samples here")."""
        st = self.ctx.state
        try:
            seed = parse_int(self.seed.value, "Seed", 0, MAX_SEED)
        except InputError as exc:
            self.ctx.error("Cannot draw samples", exc)
            return None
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
        n, g = int(self.n.value), self.guidance()

        def job(report):
            from afford_studio.pipelines import SceneSamples, predict_for_observation

            policy = resources.policy(self.ctx.resources, task)
            obs1 = observation if observation is not None else self.scene_observation(policy, scene, seed)
            report(0.1, f"sampling {n} x 2 at {label}")
            for bar in self.mode_progress.values():
                self._bar(bar, 10.0, True)

            finished = []

            def one(mode):
                out = predict_for_observation(policy, obs1, tr.c3d, tr.tau, n_samples=n, guidance=g, seed=seed,
                                              modes=(mode,), handle_axis=tr.handle_axis())
                self._bar(self.mode_progress[mode], 100.0, True)
                finished.append(mode)
                report(0.1 + 0.45 * len(finished), f"{' and '.join(finished)} done ({len(finished)}/2 modes)")
                return out

            # the two modes side by side, one torch thread each (the same draws: each mode seeds its own generator)
            futs = {m: self.ctx.resources.submit_compute(one, m) for m in ("unguided", "guided")}
            parts = {m: f.result() for m, f in futs.items()}
            out = SceneSamples(results={m: parts[m].results[m] for m in ("unguided", "guided")},
                               observation=parts["guided"].observation, affordance=parts["guided"].affordance)
            view = samples_view(out.results, label, tr.c3d, out.observation)
            view["policy"] = policy_member_text(policy, tr.c3d, tr.tau)
            return out, view

        def done(out):
            samples, view = out
            steps = len(view["tcp"]["guided"]) - 1
            view["step_shown"] = steps
            view["rate"] = g.rate
            with self.ctx.lock:
                st.samples = samples.results
                st.samples_view = view
                st.session.settings.update(theta=g.theta, rate=g.rate, n_samples=n, seed=seed)
                st.session.last_samples = view
                st.dirty = True
            if observation is None:  # the robot (and a shown rollout's object) at the samples' state: the start
                rp = self.panels.get("rollout")
                if st.rollout_view and st.rollout_view.get("joints") and rp is not None:
                    rp.replay.value = 0  # its callback moves robot and object to step 0
                elif scene.meta.get("robot_qpos") is not None:
                    with self.ctx.lock:
                        st.robot_q = [float(x) for x in scene.meta["robot_qpos"]]
            self.step.max = steps
            self.step.value = steps
            self.step.disabled = False
            self.show()
            if observation is None:
                self.ctx.view.frame_points(np.asarray(view["tcp"]["guided"][-1], float).reshape(-1, 3))

        def finished(_):
            for bar in self.mode_progress.values():
                self._bar(bar, 0.0, False)

        fut = self.ctx.run_job("Sampling", job, on_done=done, progress=self.progress)
        if fut is not None:
            fut.add_done_callback(finished)
        return fut

    @staticmethod
    def _bar(bar, value: float, visible: bool) -> None:
        try:
            bar.value = value
            bar.visible = visible
        except Exception:  # the tab is gone
            pass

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
        rate = sv.get("rate", (self.ctx.state.session.settings or {}).get("rate"))
        verb = "its gate was open (no pull at g = 0)" if rate is not None and float(rate) == 0.0 else "guidance acted"
        lines = []
        for mode in ("guided", "unguided"):
            if mode not in sv["per_step"]:
                continue
            per = np.asarray(sv["per_step"][mode])
            acted_steps = int((per[:k] > 0).sum())
            lines.append(f"{mode}: {verb} on {acted_steps} of the first {k} denoising steps "
                         f"({int(per[:k].sum())} row-steps) · min final |TCP-c| {min(sv['dist_h'][mode]):.3f} m")
        same = difference_text(sv, rate)
        self.info.content = (f"at **{sv.get('state', '?')}** · step {k}/{S}  \n" + "  \n".join(lines)
                             + f"  \nguided vs unguided final samples: **{same}**"
                             + (f"  \n{sv['policy']}" if sv.get("policy") else ""))


def policy_member_text(policy, contact, trajectory) -> str:
    """Which member of a routed checkpoint drew the samples ("" for a one-policy checkpoint)."""
    if not hasattr(policy, "route"):
        return ""
    aff = {"contact": np.asarray(contact, np.float64)[None], "trajectory": np.asarray(trajectory, np.float64)[None]}
    kind = policy.route(aff)
    member = policy.member(aff)
    return (f"policy: the **{kind or 'default'}** member ({member.cfg.action_space} actions) of the routed "
            f"checkpoint, chosen from the trajectory's motion")
