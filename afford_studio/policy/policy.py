"""``AffordancePolicy``: encoders + conditional U-Net + normalizer + DDIM sampling with optional guidance."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from afford_studio.policy.config import ExecutionConfig, GuidanceConfig, PolicyConfig
from afford_studio.policy.diffusion import ddim_mean, ddim_steps, make_scheduler, x0_and_eps
from afford_studio.policy.encoders import ObservationEncoder
from afford_studio.policy.guidance import (dsg_update, gated_contact_loss, network_gradient, project_turn,
                                          x0_gradient)
from afford_studio.policy.layout import Layout
from afford_studio.policy.normalizer import LinearNormalizer
from afford_studio.policy.unet import ConditionalUnet1D


@dataclass
class SampleTrace:
    """Everything the sampler went through (CPU tensors; S = number of DDIM steps; joints un-normalized)."""

    timesteps: torch.Tensor  # (S,) int64 train timesteps, noisiest first
    sigma: torch.Tensor  # (S,) eta = 1 sigma_k of each step (the sampler used eta = 0 when guidance is None)
    samples: torch.Tensor  # (S+1, B, T, D) a_K (initial noise) ... a_0, un-normalized, in the policy's action
    #                        space and frame (D = 9 joint targets, or 10 for a TCP action, see policy.layout)
    x0: torch.Tensor  # (S, B, T, D) a0_hat estimates (clipped), un-normalized
    tcp: torch.Tensor  # (S+1, B, T, 3) TCP path of every intermediate sample
    tcp_x0: torch.Tensor  # (S, B, T, 3) TCP path of every a0_hat estimate
    dist: torch.Tensor  # (S, B, T) ||TCP(a0_hat) - c|| (NaN without a contact point)
    active: torch.Tensor  # (S, B, T) bool, rows guidance acted on: inside the gate (theta, horizon range) at
    #                        a0_hat on a guided iteration, or in the trajectory term's gate (``traj_active``);
    #                        all False when guidance is None or disabled
    guided: torch.Tensor  # (S,) bool, iterations on which guidance was allowed to act (see ``active``)
    loss: torch.Tensor  # (S, B) L_g at a0_hat
    grad_norm: torch.Tensor  # (S, B) ||grad L_g|| per batch item (0 where inactive)
    traj_active: torch.Tensor | None = None  # (S, B, T) bool, the rows of ``active`` that the trajectory term
    #                                          (``GuidanceConfig.trajectory``) acted on; all False without it


@dataclass
class PredictResult:
    """Output of ``AffordancePolicy.predict`` (joint targets, 7 arm + 2 fingers, un-normalized; a TCP-space
    policy's targets pass through IK first and its own prediction is kept in ``native``)."""

    action: torch.Tensor  # (B, n_action, 9) executable chunk starting at obs step n_obs - 1
    action_full: torch.Tensor  # (B, horizon, 9) the whole predicted sequence
    trace: SampleTrace | None = None
    native: torch.Tensor | None = None  # (B, horizon, D) world-frame actions of the policy's own space


def _as_tensor(x, device) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x) if not torch.is_tensor(x) else x, dtype=torch.float32).to(device)


class AffordancePolicy(nn.Module):
    """AffordDP / ablations / DP3 policy (variant from ``cfg.variant``).

    Submodules: ``encoder`` (ObservationEncoder), ``unet`` (ConditionalUnet1D), ``normalizer``
    (LinearNormalizer; its statistics live in the state_dict, so a checkpoint is self-contained).
    """

    def __init__(self, cfg: PolicyConfig):
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        self.layout = Layout.of(cfg)
        for name, module in self.networks(cfg).items():
            setattr(self, name, module)
        self.scheduler = make_scheduler(cfg)
        self.register_buffer("alphas_cumprod", self.scheduler.alphas_cumprod.clone().float(), persistent=False)
        self.steps = ddim_steps(self.scheduler, cfg.inference_steps)

    @staticmethod
    def networks(cfg: PolicyConfig) -> dict[str, nn.Module]:
        """The modules holding the weights (state_dict prefixes); built alone on the ``meta`` device by
        ``checkpoint.check_file_shapes`` to compare a file's tensor shapes before allocating anything."""
        normalizer = LinearNormalizer({"action": cfg.net_action_dim, "state": cfg.net_state_dim, "affordance": 3})
        if cfg.normalize_point_cloud:  # DP3's recipe; only then, so older checkpoints keep their state_dict keys
            normalizer.add_key("point_cloud", 3)
        return {
            "encoder": ObservationEncoder(cfg),
            "unet": ConditionalUnet1D(cfg.net_action_dim, cfg.global_cond_dim, cfg.down_dims, cfg.step_embed_dim,
                                      cfg.kernel_size, cfg.n_groups),
            "normalizer": normalizer,
        }

    @property
    def device(self) -> torch.device:
        return self.alphas_cumprod.device

    # ------------------------------------------------------------------ normalizer
    def fit_normalizer(self, arrays: dict[str, torch.Tensor]) -> None:
        """Fit the normalizer from raw per-frame arrays: action (T, 9), state (T, 16), point_cloud (T, N, 3)
        (DP3's recipe), contact (T, 3), trajectory (T, L, 3) (``normalize_affordance``), each first put
        into the policy's layout (frame, crop, action space) with the frame's own contact."""
        lay = self.layout
        c = arrays.get("contact")
        rot = lay.rotation(c, arrays.get("trajectory"))  # (T, 3, 3) or None
        self.normalizer.fit("action", lay.actions_in(arrays["action"][:, None], c, rot, arrays.get("trajectory"))[:, 0])
        self.normalizer.fit("state", lay.state(arrays["state"], c, rot))
        if self.cfg.normalize_point_cloud:
            pc = arrays["point_cloud"]
            if lay.relative:  # the crop keeps points inside the ball: their range is the range it sees
                pc = pc - c[:, None, :]
                if rot is not None:
                    pc = pc @ rot
                if lay.crop_radius is not None:
                    pc = pc[pc.square().sum(-1) < lay.crop_radius ** 2]
            self.normalizer.fit("point_cloud", pc.reshape(-1, 3))
        if self.cfg.normalize_affordance:
            tr = lay.trajectory(arrays["trajectory"], c, rot)
            pts = torch.cat([lay.contact_input(c).reshape(-1, 3), tr.reshape(-1, 3)])
            self.normalizer.fit("affordance", pts)

    def _affordance(self, affordance: dict | None, B: int) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """Raw (contact (B, 3), trajectory (B, L, 3)) as tensors on the policy's device, or None."""
        if affordance is None:
            return None, None
        c = affordance.get("contact")
        tr = affordance.get("trajectory")
        c = None if c is None else _as_tensor(c, self.device).reshape(-1, 3)
        tr = None if tr is None else _as_tensor(tr, self.device).reshape(-1, self.cfg.traj_len, 3)
        if c is not None and c.shape[0] == 1 and B > 1:
            c = c.expand(B, 3)
        if tr is not None and tr.shape[0] == 1 and B > 1:
            tr = tr.expand(B, -1, -1)
        return c, tr

    def set_handle_roll(self, on: bool) -> None:
        """Run with (or without) the contact frame's handle roll (``PolicyConfig.handle_roll``); the weights
        are untouched, only how observations and actions are turned. Refused for other frames."""
        cfg = dataclasses.replace(self.cfg, handle_roll=bool(on))
        cfg.validate()
        self.cfg, self.layout = cfg, Layout.of(cfg)

    def _handle_axis(self, affordance: dict | None, contact: torch.Tensor | None) -> torch.Tensor | None:
        """The detected handle bar's axis (B, 3) (``affordance["handle_axis"]``, world), or None; read only by a
        layout with ``handle_roll``."""
        h = None if affordance is None else affordance.get("handle_axis")
        if h is None or contact is None or not self.layout.handle_roll:
            return None
        return _as_tensor(h, self.device).reshape(-1, 3).expand(contact.shape[0], 3)

    def encode(self, obs: dict, affordance: dict | None) -> torch.Tensor:  # -> (B, global_cond_dim)
        """Global condition from raw observations (B, n_obs, ...) and the raw affordance."""
        lay = self.layout
        c, tr = self._affordance(affordance, obs["point_cloud"].shape[0])
        rot = lay.rotation(c, tr, self._handle_axis(affordance, c))  # (B, 3, 3) or None
        cb = None if c is None else c[:, None, :]  # (B, 1, 3) against the n_obs axis
        rb = None if rot is None else rot[:, None]  # (B, 1, 3, 3)
        pc = lay.points(obs["point_cloud"], cb, rb)  # (B, n_obs, N, 3)
        if self.cfg.normalize_point_cloud:
            pc = self.normalizer.normalize("point_cloud", pc)
        state = self.normalizer.normalize("state", lay.state(obs["state"], cb, rb))  # (B, n_obs, state_dim)
        tr, c = lay.trajectory(tr, c, rot), lay.contact_input(c)
        if self.cfg.normalize_affordance:
            c = None if c is None else self.normalizer.normalize("affordance", c)
            tr = None if tr is None else self.normalizer.normalize("affordance", tr)
        return self.encoder(pc, state, c if self.cfg.use_contact else None, tr if self.cfg.use_traj else None)

    # ------------------------------------------------------------------ training
    def compute_loss(self, batch: dict, generator: torch.Generator | None = None) -> torch.Tensor:
        """Diffusion MSE on a batch of windows (``WindowDataset.batch`` layout, any device): against the noise
        (``prediction_type="epsilon"``) or the clean normalized actions (``"sample"``)."""
        dev = self.device
        obs = {k: v.to(dev) for k, v in batch["obs"].items()}
        aff = {k: v.to(dev) for k, v in batch["affordance"].items()}
        contact = aff.get("contact")
        rot = self.layout.rotation(contact, aff.get("trajectory"))
        action = self.normalizer.normalize("action", self.layout.actions_in(batch["action"].to(dev), contact, rot,
                                                                                aff.get("trajectory")))  # (B, T, D)
        B = action.shape[0]
        cond = self.encode(obs, aff)
        gen_dev = generator.device if generator is not None else dev
        noise = torch.randn(action.shape, generator=generator, device=gen_dev).to(dev)
        t = torch.randint(0, self.cfg.train_timesteps, (B,), generator=generator, device=gen_dev).to(dev)
        ab = self.alphas_cumprod[t][:, None, None]
        noisy = ab.sqrt() * action + (1 - ab).sqrt() * noise
        pred = self.unet(noisy, t, cond)
        return F.mse_loss(pred, noise if self.cfg.prediction_type == "epsilon" else action)

    # ------------------------------------------------------------------ inference
    def _prepare_obs(self, obs: dict, affordance: dict | None) -> tuple[dict, dict | None]:
        pc = _as_tensor(obs["point_cloud"], self.device)
        st = _as_tensor(obs["state"], self.device)
        if pc.ndim == 3:  # unbatched (n_obs, N, 3)
            pc, st = pc[None], st[None]
        if pc.shape[1] != self.cfg.n_obs or st.shape[1] != self.cfg.n_obs:
            raise ValueError(
                f"policy needs {self.cfg.n_obs} observation steps, got point_cloud {tuple(pc.shape)} "
                f"state {tuple(st.shape)}"
            )
        if st.shape[-1] != self.cfg.state_dim:
            raise ValueError(f"state has {st.shape[-1]} values, policy expects {self.cfg.state_dim}")
        if pc.shape[2] > self.cfg.input_points:  # prefix of an FPS set (as in training); the layout crops
            pc = pc[:, :, : self.cfg.input_points]
        if self.layout.relative and (affordance is None or affordance.get("contact") is None):
            raise ValueError("a contact-frame policy needs affordance['contact'] (B, 3)")
        return dict(point_cloud=pc, state=st), affordance

    def _randn(self, shape, generator) -> torch.Tensor:
        """Standard normal noise of ``shape`` (B, ...). ``generator``: None, one ``torch.Generator``, or a
        sequence of B generators, one per batch row: row b then gets exactly the draws that generator
        would give a B = 1 call, so a batched episode samples what it samples alone."""
        if isinstance(generator, (list, tuple)):
            if len(generator) != shape[0]:
                raise ValueError(f"{len(generator)} generators for a batch of {shape[0]}")
            return torch.cat([self._randn((1, *shape[1:]), g) for g in generator])
        dev = generator.device if generator is not None else self.device
        return torch.randn(shape, generator=generator, device=dev).to(self.device)

    @torch.no_grad()
    def predict(
        self,
        obs: dict,
        affordance: dict | None = None,
        guidance: GuidanceConfig | None = None,
        generator: torch.Generator | None = None,
        return_trace: bool = False,
        base_pose: np.ndarray | None = None,
        seed: int | None = None,
        execution: ExecutionConfig | None = None,
    ) -> PredictResult:
        """Sample an action sequence.

        ``obs``: point_cloud (B, n_obs, N, 3) world frame, state (B, n_obs, 16) raw (unbatched inputs get
        B = 1). ``affordance``: contact (B, 3) and trajectory (B, L, 3), raw world frame (needed by the
        affordance variants and by guidance). ``guidance=None``: deterministic eta = 0 DDIM (Diffusion
        Policy / DP3); a ``GuidanceConfig``: eta = 1 DDIM with the DSG update wherever guidance acts
        (``GuidanceConfig(enabled=False)`` is the matching unguided sampler). ``generator``/``seed`` make
        the sample reproducible; ``generator`` may also be a list of B generators (one per row: each row's
        noise is then what its generator gives alone). ``base_pose``: the robot base in the world (4x4) for FK, default identity.
        ``execution``: how the sample becomes joint targets (``ExecutionConfig``: the IK's reach mode, a path
        policy's held-gripper progress floor); None = its defaults.
        """
        execution = ExecutionConfig() if execution is None else execution
        if seed is not None and generator is None:
            generator = torch.Generator().manual_seed(seed)
        if not self.training:  # the usual case: no walk over every module (36 walks cost 0.1 s an episode)
            return self._predict(obs, affordance, guidance, generator, return_trace, base_pose, execution)
        self.eval()
        try:
            return self._predict(obs, affordance, guidance, generator, return_trace, base_pose, execution)
        finally:
            self.train(True)

    def _predict(self, obs, affordance, guidance, generator, return_trace, base_pose,
                 execution: ExecutionConfig) -> PredictResult:
        cfg = self.cfg
        obs, affordance = self._prepare_obs(obs, affordance)
        B = obs["point_cloud"].shape[0]
        cond = self.encode(obs, affordance)  # (B, global_cond_dim)
        contact, traj = self._affordance(affordance, B)
        rot = self.layout.rotation(contact, traj, self._handle_axis(affordance, contact))  # (B, 3, 3) or None
        self._check_guidance(guidance, contact, traj)
        eta = 0.0 if guidance is None else 1.0
        trace_cfg = dataclasses.replace(guidance, trajectory=False, turn=False) if guidance is not None else None
        shape = (B, cfg.horizon, cfg.net_action_dim)
        sample = self._randn(shape, generator)  # (B, T, 9) a_K

        S = len(self.steps)
        tr = None
        if return_trace:
            tr = dict(samples=[sample], x0=[], dist=[], active=[], loss=[], grad_norm=[], guided=[], traj_active=[])

        # FiLM parameters of all S steps in one pass: [(S*B, 2C, 1)] per block
        ts = torch.tensor([s.t for s in self.steps], device=self.device).repeat_interleave(B)
        films = self.unet.film(ts, cond.repeat(S, 1))

        for i, step in enumerate(self.steps):
            film = [f[i * B : (i + 1) * B] for f in films]
            net = lambda a, film=film: self.unet(a, None, None, film=film)  # noqa: E731
            x0, eps = x0_and_eps(sample, net(sample), step, cfg.prediction_type, cfg.clip_sample)  # (B, T, 9) each
            mu, std = ddim_mean(x0, eps, step, eta)
            grad = None
            gate = None
            guide_now = guidance is not None and guidance.applies_at(i, S) and std > 0
            if guidance is not None:
                d_sample = std * self._randn(shape, generator)  # same draw whether guided or not
                if guide_now:
                    want = guidance.grad_through == "x0"
                    grad, gate = x0_gradient(x0, self.normalizer, contact, guidance, base_pose, need_grad=want,
                                             layout=self.layout, rot=rot, traj=traj)
                    if guidance.grad_through == "network" and bool((gate.active | gate.traj_active).any()):
                        denoise = lambda a, net=net, step=step: x0_and_eps(  # noqa: E731
                            a, net(a), step, cfg.prediction_type, cfg.clip_sample, straight_through=True)[0]
                        grad = network_gradient(sample, denoise, self.normalizer, contact, guidance, base_pose,
                                                layout=self.layout, rot=rot, traj=traj)
                elif return_trace and contact is not None:
                    # distances for the trace only (nothing acts here): the trajectory term is not evaluated
                    _, gate = x0_gradient(x0, self.normalizer, contact, trace_cfg, base_pose, need_grad=False,
                                          layout=self.layout, rot=rot, traj=traj)
                if grad is not None:
                    sample = dsg_update(mu, d_sample, std, grad, guidance.rate, guidance.n_mode)
                else:
                    sample = mu + d_sample
            else:
                sample = mu
            if tr is not None:
                self._record_step(tr, sample, x0, gate, grad, guide_now, contact, rot, base_pose, traj)

        planned = self.normalizer.unnormalize("action", sample)  # (B, T, D) policy frame
        if execution.path_progress > 0:
            planned = self._advance_held(planned, obs["state"], contact, rot, traj, execution.path_progress)
        native = self.layout.actions_out(planned, contact, rot, traj)  # (B, T, D) world
        q_now = obs["state"][:, -1, : self.cfg.action_dim]  # (B, 9) the joints the chunk starts from
        if guidance is not None and guidance.enabled and guidance.turn_project and traj is not None:
            native = project_turn(native, traj, guidance, reference=self._tcp_now(q_now, base_pose))[0]
        action_full = self.layout.joints(native, q_now, base_pose, execution.reach)  # (B, T, 9)
        start = cfg.n_obs - 1
        result = PredictResult(action=action_full[:, start : start + cfg.n_action], action_full=action_full,
                               native=native)
        if tr is not None:
            result.trace = self._finish_trace(tr, base_pose, contact, rot, traj)
        return result

    @staticmethod
    def _tcp_now(q_now: torch.Tensor, base_pose) -> torch.Tensor:
        """The gripper's pose now as world TCP actions (B, 10), by forward kinematics of the joints ``q_now``."""
        from afford_studio.robot.panda import thread_panda
        from afford_studio.robot.state import tcp_actions

        panda = thread_panda(None if base_pose is None else np.asarray(base_pose, dtype=np.float64))
        return torch.from_numpy(tcp_actions(q_now.detach().cpu().double().numpy(), panda)).to(q_now)

    def _check_guidance(self, guidance: GuidanceConfig | None, contact, traj) -> None:
        """Refuse a guidance config the sampler cannot follow (before any sampling)."""
        if guidance is None:
            return
        guidance.validate(self.cfg.horizon, self.cfg.inference_steps)
        if guidance.enabled and contact is None:
            raise ValueError("guidance needs affordance['contact'] (B, 3)")
        if guidance.enabled and (guidance.trajectory or guidance.turn or guidance.turn_project) and traj is None:
            raise ValueError("trajectory guidance needs affordance['trajectory'] (B, L, 3)")
        if guidance.enabled and (guidance.turn or guidance.turn_project) and not self.layout.actions.tcp_targets:
            raise ValueError("turn guidance reads the gripper's rotation from TCP actions; this policy predicts "
                             f"{self.layout.actions.name} actions")

    def _advance_held(self, a, state, contact, rot, traj, rate: float):
        """The held-gripper progress floor (``ExecutionConfig.path_progress``) on path actions ``a`` (B, T, 11)."""
        if not hasattr(self.layout.actions, "advance_held"):
            raise ValueError("path_progress needs a path-action checkpoint (train --layout path_up)")
        return self.layout.actions.advance_held(a, state, contact, rot, traj, self.cfg.n_obs - 1, rate)

    def _record_step(self, tr: dict, sample, x0, gate, grad, guide_now: bool, contact, rot, base_pose,
                     traj=None) -> None:
        """Append one DDIM iteration to the trace ``tr``: the sample, a0_hat, the gate's distances, the rows
        guidance acted on (contact and trajectory terms), the loss and the gradient norm."""
        B, T = sample.shape[0], self.cfg.horizon
        if gate is None and contact is not None:  # eta = 0 sampler: distances only, no gate
            gate = gated_contact_loss(x0, self.normalizer, contact, GuidanceConfig(theta=0.0), base_pose,
                                      layout=self.layout, rot=rot, traj=traj)
        tr["samples"].append(sample)
        tr["x0"].append(x0)
        tr["guided"].append(guide_now)
        tr["dist"].append(gate.dist.cpu() if gate is not None else torch.full((B, T), float("nan")))
        # "active" means guidance acted on that row: only on guided iterations. The unguided (enabled=False)
        # sampler still records distances, but its gate never acts, so it reports no active step.
        acted = gate is not None and guide_now
        none = torch.zeros(B, T, dtype=torch.bool)
        tj = gate.traj_active.cpu() if acted and gate.traj_active is not None else none
        tr["active"].append(gate.active.cpu() | tj if acted else none)
        tr["traj_active"].append(tj)
        tr["loss"].append(gate.loss.detach().cpu() if gate is not None else torch.zeros(B))
        tr["grad_norm"].append(grad.flatten(1).norm(dim=1).cpu() if grad is not None else torch.zeros(B))

    def _finish_trace(self, tr: dict, base_pose, contact: torch.Tensor | None, rot: torch.Tensor | None,
                      traj: torch.Tensor | None = None) -> SampleTrace:
        un = lambda x: self.normalizer.unnormalize("action", torch.stack(x)).cpu()  # noqa: E731
        samples, x0 = un(tr["samples"]), un(tr["x0"])
        c = None if contact is None else contact.cpu()
        rc = None if rot is None else rot.cpu()
        tj = None if traj is None else traj.cpu()
        tcp_positions = lambda a: self.layout.tcp(a, c, base_pose, rc, tj)  # noqa: E731  (S, B, T, D) -> (S, B, T, 3)
        return SampleTrace(
            timesteps=torch.tensor([s.t for s in self.steps], dtype=torch.int64),
            sigma=torch.tensor([s.sigma for s in self.steps], dtype=torch.float32),
            samples=samples,
            x0=x0,
            tcp=tcp_positions(samples),
            tcp_x0=tcp_positions(x0),
            dist=torch.stack(tr["dist"]),
            active=torch.stack(tr["active"]),
            guided=torch.tensor(tr["guided"], dtype=torch.bool),
            loss=torch.stack(tr["loss"]),
            grad_norm=torch.stack(tr["grad_norm"]),
            traj_active=torch.stack(tr["traj_active"]),
        )
