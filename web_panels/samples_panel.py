"""Samples panel: N policy samples for the current scene as TCP paths (FK of the predicted joints), with
and without guidance side by side, a slider over the denoising steps, the threshold theta as a sphere
around the contact point, active guidance steps highlighted; rate and theta editable live."""

from __future__ import annotations

import numpy as np

from web_panels import resources
from web_panels.context import TabContext
from web_panels.draw import ACTIVE_COLOR, GUIDED_COLOR, UNGUIDED_COLOR, polyline_segments

SIDE_OFFSET = {"unguided": np.zeros(3), "guided": np.zeros(3)}


class SamplesPanel:
    def __init__(self, ctx: TabContext, panels: dict):
        self.ctx = ctx
        gui = ctx.client.gui
        self.n = gui.add_slider("Samples", 1, 16, 1, 4)
        self.theta = gui.add_slider("Guidance θ (m)", 0.01, 0.5, 0.01, 0.15)
        self.rate = gui.add_slider("Guidance rate g", 0.0, 1.0, 0.05, 0.5)
        self.seed = gui.add_number("Seed", 0, min=0, step=1)
        self.live = gui.add_checkbox("Resample when θ / g change", True)
        self.show_unguided = gui.add_checkbox("Show unguided (blue)", True)
        self.show_guided = gui.add_checkbox("Show guided (green)", True)
        self.draw_button = gui.add_button("Draw samples", icon="wand")
        self.step = gui.add_slider("Denoising step", 0, 10, 1, 10, disabled=True)
        self.info = gui.add_markdown("*needs a transfer (Memory tab) and a policy checkpoint*")
        self.progress = gui.add_progress_bar(0.0, visible=False, animated=True)
        self.draw_button.on_click(lambda _: self.sample())
        self.step.on_update(lambda _: self.draw())
        self.show_guided.on_update(lambda _: self.draw())
        self.show_unguided.on_update(lambda _: self.draw())
        for h in (self.theta, self.rate):
            h.on_update(lambda _: self.sample() if self.live.value and self.ctx.state.samples else self._theta_sphere())
        ctx.on("transfer_changed", self._theta_sphere)
        ctx.on("scene_changed", lambda: ctx.client.scene.remove_by_name("/samples"))

    def guidance(self):
        from afford_studio.policy.config import GuidanceConfig

        return GuidanceConfig(theta=float(self.theta.value), rate=float(self.rate.value))

    def _theta_sphere(self) -> None:
        res = self.ctx.state.transfer
        if res is not None:
            self.ctx.client.scene.add_icosphere("/samples/theta", radius=float(self.theta.value), color=ACTIVE_COLOR,
                                                opacity=0.15, position=res.c3d)

    def sample(self):
        st = self.ctx.state
        if st.scene is None or st.transfer is None:
            self.ctx.error("Nothing to condition on", "load a scene and run a transfer first")
            return None
        task = st.session.task
        scene, tr = st.scene, st.transfer
        n, seed, g = int(self.n.value), int(self.seed.value), self.guidance()

        def job(report):
            from afford_studio.pipelines import predict_for_scene

            policy = resources.policy(self.ctx.resources, task)
            report(0.3, f"sampling {n} x 2")
            return predict_for_scene(policy, scene, tr.c3d, tr.tau, n_samples=n, guidance=g, seed=seed)

        def done(samples):
            with self.ctx.lock:
                st.samples = samples.results
                st.session.settings.update(theta=g.theta, rate=g.rate, n_samples=n, seed=seed)
                st.session.last_samples = {m: r.trace.tcp[-1].numpy().round(4).tolist() for m, r in samples.results.items()}
                st.dirty = True
            steps = int(samples.results["guided"].trace.samples.shape[0]) - 1
            self.step.max = steps
            self.step.value = steps
            self.step.disabled = False
            self.draw()

        return self.ctx.run_job("Sampling", job, on_done=done, progress=self.progress)

    def draw(self) -> None:
        st = self.ctx.state
        if not st.samples:
            return
        s = self.ctx.client.scene
        k = int(self.step.value)
        lines = []
        for mode, color, show in (("unguided", UNGUIDED_COLOR, self.show_unguided.value),
                                  ("guided", GUIDED_COLOR, self.show_guided.value)):
            s.remove_by_name(f"/samples/{mode}")
            if not show or mode not in st.samples:
                continue
            tr = st.samples[mode].trace
            tcp = tr.tcp[min(k, tr.tcp.shape[0] - 1)].numpy()  # (B, T, 3)
            for b in range(tcp.shape[0]):
                s.add_line_segments(f"/samples/{mode}/path{b}", polyline_segments(tcp[b]), colors=color, thickness=0.004)
            if mode == "guided" and k < tr.active.shape[0]:
                act = tr.active[k].numpy()  # (B, T)
                pts = tcp[act]
                if len(pts):
                    s.add_point_cloud("/samples/guided/active", points=pts.astype(np.float32), colors=ACTIVE_COLOR, point_size=0.015, point_shape="circle")
            d = tr.dist[min(k, tr.dist.shape[0] - 1)].numpy()
            lines.append(f"{mode}: min TCP-contact {np.nanmin(d):.3f} m, active steps {int(tr.active[:k].sum()) if k else 0}")
        self._theta_sphere()
        self.info.content = f"step {k}/{self.step.max}  \n" + "  \n".join(lines)
