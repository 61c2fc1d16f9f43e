"""Adaptive affordance guidance: the DSG update, the gate, and bit-exactness when nothing is in the gate."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from afford_studio.policy.config import GuidanceConfig, tiny_config
from afford_studio.data.dataset import WindowDataset
from afford_studio.policy.guidance import dsg_update
from afford_studio.policy.policy import AffordancePolicy
from afford_studio.policy.synthetic import write_synthetic_zarr
from afford_studio.robot.torch_fk import tcp_positions


def _make(path, variant):
    cfg = tiny_config(variant)
    ds = WindowDataset(path, cfg.horizon, cfg.n_obs, cfg.n_action, cfg.n_points)
    torch.manual_seed(1)
    pol = AffordancePolicy(cfg)
    pol.fit_normalizer(ds.arrays)
    pol.eval()
    return pol, ds.batch(torch.arange(0, 40, 10))  # 4 windows


@pytest.fixture(scope="module")
def zarr_path(tmp_path_factory):
    return write_synthetic_zarr(tmp_path_factory.mktemp("guid") / "syn.zarr", n_episodes=2, n_points=64, seed=2)


@pytest.fixture(scope="module")
def setup(zarr_path):
    return _make(zarr_path, "afforddp")


class GaussianDenoiser(nn.Module):
    """The exact noise predictor of a Gaussian prior N(m, s^2 I) on normalized actions.

    Stands in for the U-Net so the test isolates the sampler: its samples are smooth in a_k (as a trained
    network's are) and independent of the affordance (so moving the contact changes only the guidance).
    """

    def __init__(self, alphas_cumprod: torch.Tensor, m: torch.Tensor, s: float, prediction_type: str = "epsilon"):
        super().__init__()
        self.ab, self.m, self.s, self.prediction_type = alphas_cumprod, m, s, prediction_type

    def film(self, t, cond):
        return [self.ab[t][:, None, None]]

    def forward(self, x, t, cond, film=None):
        ab = film[0] if film is not None else self.ab[torch.as_tensor(t).expand(x.shape[0])][:, None, None]
        sa, v = ab.sqrt(), self.s**2
        x0 = self.m + sa * v / (ab * v + 1 - ab) * (x - sa * self.m)
        return x0 if self.prediction_type == "sample" else (x - sa * x0) / (1 - ab).sqrt()


@pytest.fixture(scope="module", params=["epsilon", "sample"])
def setup_gauss(zarr_path, request):
    cfg = tiny_config("dp3", prediction_type=request.param)
    ds = WindowDataset(zarr_path, cfg.horizon, cfg.n_obs, cfg.n_action, cfg.n_points)
    pol = AffordancePolicy(cfg)
    pol.fit_normalizer(ds.arrays)
    m = pol.normalizer.normalize("action", ds.arrays["action"]).mean(0)
    pol.unet = GaussianDenoiser(pol.alphas_cumprod, m, 0.3, request.param)
    return pol.eval(), ds.batch(torch.arange(0, 36, 3))  # 12 windows


def test_dsg_update_radius_and_plain_fallback():
    g = torch.Generator().manual_seed(0)
    mu, z = torch.randn(3, 8, 9, generator=g), torch.randn(3, 8, 9, generator=g)
    grad = torch.randn(3, 8, 9, generator=g)
    grad[1] = 0  # item 1: nothing in the gate
    sigma = 0.3
    out = dsg_update(mu, sigma * z, sigma, grad, rate=0.5, n_mode="TD")
    r = math.sqrt(8 * 9) * sigma
    step = (out - mu).flatten(1).norm(dim=1)
    torch.testing.assert_close(step[[0, 2]], torch.tensor([r, r]))
    assert torch.equal(out[1], mu[1] + sigma * z[1])
    # rate 1: the step is exactly d* = -r grad/|grad|
    out1 = dsg_update(mu, sigma * z, sigma, grad, rate=1.0, n_mode="TD")
    torch.testing.assert_close(out1[0] - mu[0], -r * grad[0] / grad[0].norm())
    # per-row mode: rows with zero gradient fall back row by row, others move by sqrt(9) sigma
    grad_rows = grad.clone()
    grad_rows[0, 3:] = 0
    outd = dsg_update(mu, sigma * z, sigma, grad_rows, rate=0.5, n_mode="D")
    torch.testing.assert_close((outd[0, :3] - mu[0, :3]).norm(dim=-1), torch.full((3,), 3 * sigma))
    assert torch.equal(outd[0, 3:], mu[0, 3:] + sigma * z[0, 3:])


def _run(pol, b, guidance, contact=None, seed=7, trace=False):
    aff = dict(b["affordance"])
    if contact is not None:
        aff["contact"] = contact
    return pol.predict(b["obs"], aff, guidance=guidance, seed=seed, return_trace=trace)


@pytest.mark.parametrize(
    "kw",
    [dict(), dict(n_mode="TD"), dict(grad_through="network"), dict(rate=1.0, open_gripper_only=True)],
)
def test_nothing_within_theta_is_bit_identical_to_unguided(setup, kw):
    pol, b = setup
    off = _run(pol, b, GuidanceConfig(enabled=False), trace=True)
    on = _run(pol, b, GuidanceConfig(theta=1e-4, **kw), trace=True)
    assert not on.trace.active.any()
    assert torch.equal(on.action_full, off.action_full)
    assert torch.equal(on.trace.samples, off.trace.samples)
    # a contact point far from every TCP (it also changes the network's condition, so compare like with like)
    far_c = torch.full((4, 3), 10.0)
    far = _run(pol, b, GuidanceConfig(theta=0.2, **kw), contact=far_c)
    far_off = _run(pol, b, GuidanceConfig(enabled=False), contact=far_c)
    assert torch.equal(far.action_full, far_off.action_full)


def test_guidance_outside_its_step_range_is_bit_identical(setup):
    pol, b = setup
    off = _run(pol, b, GuidanceConfig(enabled=False))
    none = _run(pol, b, GuidanceConfig(theta=10.0, first_step=9))  # only the sigma = 0 step
    assert torch.equal(none.action_full, off.action_full)
    some = _run(pol, b, GuidanceConfig(theta=10.0, first_step=5))
    assert not torch.equal(some.action_full, off.action_full)


@pytest.mark.parametrize("kw", [dict(), dict(n_mode="TD"), dict(grad_through="network")])
def test_guidance_pulls_tcp_toward_contact(setup_gauss, kw):
    pol, b = setup_gauss
    base = _run(pol, b, GuidanceConfig(enabled=False))
    tcp = tcp_positions(base.action_full)  # (B, T, 3) unguided TCP path
    # contact 3 cm off the unguided TCP of horizon step 5, so a few steps are within theta
    contact = tcp[:, 5] + torch.tensor([0.0, 0.03, 0.0])
    theta = 0.08
    d0 = (tcp - contact[:, None]).norm(dim=-1)
    gated = d0 < theta
    assert gated.any(-1).all()
    guided = _run(pol, b, GuidanceConfig(theta=theta, **kw), contact=contact, trace=True)
    d1 = (tcp_positions(guided.action_full) - contact[:, None]).norm(dim=-1)
    assert guided.trace.active.any()
    mean0 = d0[gated].mean()
    mean1 = d1[gated].mean()
    assert mean1 < 0.8 * mean0, (mean0, mean1)
    assert (d1.min(-1).values < d0.min(-1).values).float().mean() >= 0.75
    assert not torch.equal(guided.action_full, base.action_full)


def test_guidance_requires_contact_and_validates(setup):
    pol, b = setup
    with pytest.raises(ValueError, match="contact"):
        pol.predict(b["obs"], {"trajectory": b["affordance"]["trajectory"]}, guidance=GuidanceConfig())
    with pytest.raises(ValueError, match="rate"):
        _run(pol, b, GuidanceConfig(rate=2.0))
    with pytest.raises(ValueError, match="horizon range"):
        _run(pol, b, GuidanceConfig(horizon_start=5, horizon_stop=3))


@pytest.mark.parametrize("base", [None, "moved"])
def test_closed_form_gradient_matches_autograd_through_tcp_positions(setup, base):
    from afford_studio.policy.guidance import x0_gradient, x0_gradient_autograd

    pol, b = setup
    base_pose = None
    if base == "moved":
        c, s = math.cos(0.3), math.sin(0.3)
        base_pose = torch.tensor([[c, -s, 0, 0.1], [s, c, 0, -0.2], [0, 0, 1, 0.05], [0, 0, 0, 1]], dtype=torch.float64)
    a0 = pol.normalizer.normalize("action", b["action"])
    tcp = tcp_positions(b["action"], base_pose)
    contact = tcp[:, 3] + 0.02
    cfg = GuidanceConfig(theta=0.1, horizon_start=1)
    g1, gate1 = x0_gradient(a0, pol.normalizer, contact, cfg, base_pose)
    g2, gate2 = x0_gradient_autograd(a0, pol.normalizer, contact, cfg, base_pose)
    assert gate1.active.any() and torch.equal(gate1.active, gate2.active)
    assert not gate1.active[:, 0].any()  # outside the horizon range
    torch.testing.assert_close(gate1.tcp, gate2.tcp, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(gate1.loss, gate2.loss, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(g1, g2, atol=1e-4, rtol=1e-4)
    assert torch.equal(g1[..., 7:], torch.zeros_like(g1[..., 7:]))  # fingers do not move the TCP
