"""Post-contact trajectory guidance (``GuidanceConfig.trajectory``): the polyline projection, the closed-form
gradient against autograd (joint, contact-frame TCP and aligned-frame TCP layouts), exact zeros and the plain
DDIM step where the term's gate is shut, identity with the option off, the pull onto tau, validation and the
eval option that turns it on."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from afford_studio.data.dataset import WindowDataset
from afford_studio.policy.config import GuidanceConfig, tiny_config
from afford_studio.policy.guidance import dsg_update, project_to_polyline, x0_gradient, x0_gradient_autograd
from afford_studio.policy.layout import aligned_rotation
from afford_studio.policy.policy import AffordancePolicy
from afford_studio.policy.synthetic import write_synthetic_zarr
from afford_studio.robot.torch_fk import tcp_positions

CENTRIC = dict(frame="contact", action_space="tcp", crop_radius=0.3)
ALIGNED = dict(CENTRIC, frame="aligned")
SHIFT = torch.tensor([0.012, -0.007, 0.009])  # tau: the batch's own TCP path moved by ~1.7 cm


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return write_synthetic_zarr(tmp_path_factory.mktemp("trajg") / "syn.zarr", n_episodes=2, n_points=96, seed=3)


def _fitted(store, variant="afforddp", **layout):
    cfg = tiny_config(variant, **layout, scene_points=96)
    ds = WindowDataset(store, cfg.horizon, cfg.n_obs, cfg.n_action, cfg.input_points)
    torch.manual_seed(0)
    pol = AffordancePolicy(cfg)
    pol.fit_normalizer(ds.arrays)
    return pol.eval(), ds.batch(torch.arange(0, 40, 10))  # 4 windows


@pytest.fixture(scope="module", params=["paper", "centric", "aligned"])
def fitted(store, request):
    layout = {"paper": {}, "centric": CENTRIC, "aligned": ALIGNED}[request.param]
    return _fitted(store, **layout)


def _a0_and_frame(pol, b):
    """Normalized clean actions of the batch in the policy's space, the contact, the frame's rotation and
    the world TCP path (B, T, 3)."""
    c = b["affordance"]["contact"]
    rot = pol.layout.rotation(c, b["affordance"]["trajectory"])
    a0 = pol.normalizer.normalize("action", pol.layout.actions_in(b["action"], c, rot))
    return a0, c, rot, tcp_positions(b["action"])


def test_project_to_polyline_nearest_point_on_segments():
    poly = np.array([[[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [1, 1, 0]]])  # an L with a repeated last waypoint
    p = np.array([[[0.5, 0.2, 0.0], [1.3, 0.5, 0.1], [-0.4, 0.1, 0.0], [1.2, 1.5, 0.0], [0.9, 0.05, 0.0]]])
    want = np.array([[[0.5, 0, 0], [1, 0.5, 0], [0, 0, 0], [1, 1, 0], [0.9, 0, 0]]])
    np.testing.assert_allclose(project_to_polyline(p, poly), want, atol=1e-12)
    one = np.array([[[0.2, 0.3, 0.4]]])  # a one-point "polyline" is that point
    np.testing.assert_allclose(project_to_polyline(p, one), np.broadcast_to(one, p.shape))


OPEN_WIDTH = 0.05  # the synthetic demos' finger widths are 0.08 (open) and 0.02 (closed on the handle)


def test_closed_form_trajectory_gradient_matches_autograd(fitted):
    pol, b = fitted
    a0, c, rot, tcp = _a0_and_frame(pol, b)
    width = pol.layout.width(pol.normalizer.unnormalize("action", a0))
    closed = (width < OPEN_WIDTH) & (torch.arange(a0.shape[1]) >= 1)
    assert closed.any() and not closed.all()
    tau = tcp + SHIFT  # (B, T=8, 3): the tiny config's traj_len is 8 too
    for theta in (0.0, 0.1):  # the trajectory term alone, and together with the contact term
        cfg = GuidanceConfig(theta=theta, trajectory=True, traj_theta=0.05, open_width=OPEN_WIDTH, horizon_start=1)
        g1, gate1 = x0_gradient(a0, pol.normalizer, c, cfg, layout=pol.layout, rot=rot, traj=tau)
        g2, gate2 = x0_gradient_autograd(a0, pol.normalizer, c, cfg, layout=pol.layout, rot=rot, traj=tau)
        assert torch.equal(gate1.traj_active, closed) and torch.equal(gate2.traj_active, closed)
        assert torch.equal(gate1.active, gate2.active)
        torch.testing.assert_close(gate1.loss, gate2.loss, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(g1, g2, atol=1e-3, rtol=1e-3)  # float64 closed form vs float32 autograd
        if theta == 0.0:
            assert torch.all(g1[~closed] == 0) and torch.all(g1[closed].abs().sum(-1) > 0)
    # tau collapsed onto one point t per item: proj = t, so each gated row's dL/dp is (p - t) / |p - t|
    t = tcp[:, 3] + SHIFT  # (B, 3)
    point = t[:, None].expand(-1, 8, -1).contiguous()
    cfg = GuidanceConfig(theta=0.0, trajectory=True, traj_theta=0.2, open_width=OPEN_WIDTH)
    g1, gate = x0_gradient(a0, pol.normalizer, c, cfg, layout=pol.layout, rot=rot, traj=point)
    d = (tcp - t[:, None]).norm(dim=-1)
    assert torch.equal(gate.traj_active, (d < 0.2) & (width < OPEN_WIDTH)) and gate.traj_active.any()
    torch.testing.assert_close(gate.loss, torch.where(gate.traj_active, d, 0).sum(-1).to(gate.loss), atol=1e-5, rtol=1e-5)
    if pol.cfg.action_space == "tcp":  # d p / d a is the frame's rotation on the position block: R^T u / scale
        u = ((tcp - t[:, None]) / d[..., None]).double()  # (B, T, 3)
        R = torch.eye(3, dtype=torch.float64).expand(a0.shape[0], 3, 3) if rot is None else rot.double()
        want = torch.einsum("bij,bti->btj", R, u) / getattr(pol.normalizer, "action").scale[:3].double()
        want = torch.where(gate.traj_active[..., None], want, torch.zeros_like(want))
        torch.testing.assert_close(g1[..., :3].double(), want, atol=1e-4, rtol=1e-4)
        assert torch.all(g1[..., 3:] == 0)


def test_open_or_far_rows_get_exact_zeros_and_the_plain_step(fitted):
    pol, b = fitted
    a0, c, rot, tcp = _a0_and_frame(pol, b)
    width = pol.layout.width(pol.normalizer.unnormalize("action", a0))
    tau = tcp + SHIFT
    tau[:2] += 1.0  # items 0, 1: tau a metre away from every predicted TCP
    cfg = GuidanceConfig(theta=0.0, trajectory=True, traj_theta=0.05, open_width=OPEN_WIDTH)
    grad, gate = x0_gradient(a0, pol.normalizer, c, cfg, layout=pol.layout, rot=rot, traj=tau)
    shut = ~gate.traj_active
    assert (width[:2] < OPEN_WIDTH).any()  # closed rows among the far items
    assert gate.traj_active[2:].any() and not gate.traj_active[:2].any()
    assert torch.equal(gate.traj_active[2:], width[2:] < OPEN_WIDTH)  # near tau: only the open rows are left out
    assert torch.all(grad[shut] == 0)
    g = torch.Generator().manual_seed(3)
    mu, z = torch.randn(a0.shape, generator=g), torch.randn(a0.shape, generator=g)
    out = dsg_update(mu, 0.2 * z, 0.2, grad, rate=0.5, n_mode="D")
    assert torch.equal(out[shut], (mu + 0.2 * z)[shut])  # bit for bit the plain eta = 1 DDIM step
    assert not (out[~shut] == (mu + 0.2 * z)[~shut]).all(-1).any()
    # every row open (wider than open_width): nothing in the gate, no gradient at all
    cfg = GuidanceConfig(theta=0.0, trajectory=True, traj_theta=0.05, open_width=0.01)
    none, gate = x0_gradient(a0, pol.normalizer, c, cfg, layout=pol.layout, rot=rot, traj=tcp + SHIFT)
    assert none is None and not gate.traj_active.any()


def _predict(pol, b, guidance, traj=None, seed=11):
    aff = dict(b["affordance"])
    if traj is not None:
        aff["trajectory"] = traj
    return pol.predict(b["obs"], aff, guidance=guidance, seed=seed, return_trace=True)


@pytest.mark.parametrize("kw", [dict(), dict(grad_through="network"), dict(n_mode="TD")])
def test_trajectory_off_or_shut_gate_is_bit_identical(store, kw):
    pol, b = _fitted(store, **ALIGNED)
    base = _predict(pol, b, GuidanceConfig(theta=0.1, **kw))
    off = _predict(pol, b, GuidanceConfig(theta=0.1, trajectory=False, traj_theta=0.3, **kw))
    assert torch.equal(base.trace.samples, off.trace.samples)
    assert torch.equal(base.trace.active, off.trace.active) and not off.trace.traj_active.any()
    # the option on, its gate shut (a gate radius no predicted TCP meets): the contact guidance's result
    shut = _predict(pol, b, GuidanceConfig(theta=0.1, trajectory=True, traj_theta=1e-9, open_width=10.0, **kw))
    assert torch.equal(base.trace.samples, shut.trace.samples) and not shut.trace.traj_active.any()
    assert torch.equal(base.action_full, shut.action_full)
    # nothing in either gate: the unguided eta = 1 sampler, draw for draw
    unguided = _predict(pol, b, GuidanceConfig(enabled=False))
    neither = _predict(pol, b, GuidanceConfig(theta=1e-9, trajectory=True, traj_theta=1e-9, **kw))
    assert torch.equal(unguided.trace.samples, neither.trace.samples)
    assert not neither.trace.active.any()


class GaussianDenoiser(torch.nn.Module):
    """The exact x0 predictor of a Gaussian prior N(m, s^2 I) on normalized actions: smooth in a_k and blind
    to the affordance, so only guidance moves the samples."""

    def __init__(self, alphas_cumprod, m, s):
        super().__init__()
        self.ab, self.m, self.s = alphas_cumprod, m, s

    def film(self, t, cond):
        return [self.ab[t][:, None, None]]

    def forward(self, x, t, cond, film=None):
        ab, v = film[0], self.s**2
        return self.m + ab.sqrt() * v / (ab * v + 1 - ab) * (x - ab.sqrt() * self.m)


@pytest.fixture(scope="module")
def gauss(store):
    cfg = tiny_config("dp3", prediction_type="sample", scene_points=96)
    ds = WindowDataset(store, cfg.horizon, cfg.n_obs, cfg.n_action, cfg.input_points)
    pol = AffordancePolicy(cfg)
    pol.fit_normalizer(ds.arrays)
    m = pol.normalizer.normalize("action", ds.arrays["action"]).mean(0)
    pol.unet = GaussianDenoiser(pol.alphas_cumprod, m, 0.3)
    return pol.eval(), ds.batch(torch.arange(0, 36, 3))  # 12 windows


def _poly_dist(p, tau):
    return torch.from_numpy(np.linalg.norm(p.double().numpy() - project_to_polyline(p.double().numpy(),
                                                                                     tau.double().numpy()), axis=-1))


def test_trajectory_guidance_pulls_closed_rows_onto_tau(gauss):
    pol, b = gauss
    far_c = torch.full((12, 3), 10.0)  # the contact term never acts
    aff = {"contact": far_c}
    base = pol.predict(b["obs"], aff, guidance=GuidanceConfig(enabled=False), seed=4)
    tcp = tcp_positions(base.action_full)  # (B, T, 3)
    tau = tcp + torch.tensor([0.0, 0.025, 0.0])
    d0 = _poly_dist(tcp, tau)
    cfg = GuidanceConfig(theta=0.05, trajectory=True, traj_theta=0.06, open_width=1.0)  # every row closed
    res = pol.predict(b["obs"], dict(aff, trajectory=tau), guidance=cfg, seed=4, return_trace=True)
    d1 = _poly_dist(tcp_positions(res.action_full), tau)
    tr = res.trace
    assert tr.traj_active.any() and torch.equal(tr.active, tr.traj_active)  # only the trajectory term acted
    assert not (tr.traj_active & ~tr.guided[:, None, None]).any()
    assert d1.mean() < 0.8 * d0.mean(), (d0.mean(), d1.mean())
    # an open gripper on every row (width > open_width): the same sampler, untouched
    opened = pol.predict(b["obs"], dict(aff, trajectory=tau), seed=4, return_trace=True,
                         guidance=GuidanceConfig(theta=0.05, trajectory=True, traj_theta=0.06, open_width=1e-6))
    assert torch.equal(opened.action_full, base.action_full) and not opened.trace.active.any()


def test_trajectory_guidance_validation(gauss):
    pol, b = gauss
    for bad in (0.0, -0.1, math.nan, math.inf):
        with pytest.raises(ValueError, match=r"GuidanceConfig.traj_theta must be a finite number > 0 \(metres\)"):
            pol.predict(b["obs"], {"contact": b["affordance"]["contact"]},
                        guidance=GuidanceConfig(trajectory=True, traj_theta=bad))
    with pytest.raises(ValueError, match=r"GuidanceConfig.open_width must be a finite number > 0"):
        pol.predict(b["obs"], dict(b["affordance"]), guidance=GuidanceConfig(trajectory=True, open_width=0.0))
    with pytest.raises(ValueError, match=r"trajectory guidance needs affordance\['trajectory'\] \(B, L, 3\)"):
        pol.predict(b["obs"], {"contact": b["affordance"]["contact"]}, guidance=GuidanceConfig(trajectory=True))
    with pytest.raises(ValueError, match=r"trajectory guidance needs affordance\['trajectory'\]"):
        x0_gradient(torch.zeros(1, 8, 9), pol.normalizer, torch.zeros(1, 3), GuidanceConfig(trajectory=True))
    # the option off: no trajectory needed; a bad radius is refused even while its term is off
    pol.predict(b["obs"], {"contact": b["affordance"]["contact"]}, guidance=GuidanceConfig())
    with pytest.raises(ValueError, match="traj_theta"):
        pol.predict(b["obs"], {"contact": b["affordance"]["contact"]}, guidance=GuidanceConfig(traj_theta=0.0))


def test_eval_option_reaches_the_guidance_config(tmp_path):
    from afford_studio.errors import UsageError
    from afford_studio.eval.commands import resolve_source
    from afford_studio.eval.controllers import guidance_for

    (tmp_path / "ckpt").mkdir()
    ck = str(tmp_path / "ckpt")
    cfg = tiny_config("afforddp")
    src = resolve_source("checkpoint", ck, "afforddp", "default", guidance_trajectory=True)
    g = guidance_for(cfg, src)
    assert (g.enabled, g.trajectory, g.traj_theta, g.theta) == (True, True, 0.05, 0.05)
    g = guidance_for(cfg, resolve_source("checkpoint", ck, "afforddp", "on", guidance_trajectory=True,
                                         guidance_traj_theta=0.08))
    assert (g.trajectory, g.traj_theta) == (True, 0.08)
    assert guidance_for(cfg, resolve_source("checkpoint", ck, "afforddp", "default")).trajectory is False
    assert "trajectory" in src.label
    with pytest.raises(UsageError, match="trajectory guidance needs guidance on; this run's guidance is 'off'"):
        resolve_source("checkpoint", ck, "contact_traj", "default", guidance_trajectory=True)
    with pytest.raises(UsageError, match="--guidance-traj-theta: must be a finite number > 0"):
        resolve_source("checkpoint", ck, "afforddp", "on", guidance_trajectory=True, guidance_traj_theta=-1.0)
    with pytest.raises(UsageError, match="it needs --guidance-trajectory"):
        resolve_source("checkpoint", ck, "afforddp", "on", guidance_traj_theta=0.1)
