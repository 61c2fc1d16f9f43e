"""Policy network: the four variants build and run, shapes, DDIM arithmetic vs diffusers, determinism."""

from __future__ import annotations

import pytest
import torch

from afford_studio.policy.config import VARIANTS, GuidanceConfig, PolicyConfig, preset, tiny_config
from afford_studio.data.dataset import WindowDataset
from afford_studio.policy.encoders import ObservationEncoder
from afford_studio.policy.policy import AffordancePolicy
from afford_studio.policy.synthetic import write_synthetic_zarr
from afford_studio.policy.unet import ConditionalUnet1D, TemporalConv


@pytest.fixture(scope="module")
def zarr_path(tmp_path_factory):
    return write_synthetic_zarr(tmp_path_factory.mktemp("pol") / "syn.zarr", n_episodes=2, n_points=64, seed=0)


def _policy(zarr_path, variant="afforddp", **kw):
    cfg = tiny_config(variant, **kw)
    ds = WindowDataset(zarr_path, cfg.horizon, cfg.n_obs, cfg.n_action, cfg.n_points)
    torch.manual_seed(0)
    pol = AffordancePolicy(cfg)
    pol.fit_normalizer(ds.arrays)
    return pol, ds


def test_presets_and_feature_widths():
    cpu, paper = preset("cpu"), preset("paper")
    assert (paper.n_points, paper.horizon, paper.n_obs, paper.n_action) == (4096, 16, 2, 8)
    assert paper.down_dims == (512, 1024, 2048) and paper.batch_size == 128 and paper.train_timesteps == 500
    assert paper.inference_steps == 10 and paper.beta_schedule == "squaredcos_cap_v2"
    assert (paper.lr, paper.weight_decay) == (1e-4, 1e-6)
    assert cpu.obs_feat_dim == 256 and cpu.global_cond_dim == 512
    assert preset("cpu", "contact").obs_feat_dim == 192
    assert preset("cpu", "contact_traj").obs_feat_dim == 256
    assert preset("cpu", "dp3").obs_feat_dim == 128
    assert PolicyConfig.from_dict(cpu.to_dict()) == cpu
    with pytest.raises(ValueError, match="unknown policy variant"):
        PolicyConfig(variant="nope").validate()
    with pytest.raises(ValueError, match="divisible"):
        PolicyConfig(horizon=9).validate()


@pytest.mark.parametrize("variant", VARIANTS)
def test_variants_build_train_and_predict(zarr_path, variant):
    pol, ds = _policy(zarr_path, variant)
    b = ds.batch(torch.arange(4))
    loss = pol.compute_loss(b, torch.Generator().manual_seed(0))
    loss.backward()
    assert torch.isfinite(loss)
    grads = [p.grad for p in pol.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)
    cond = pol.encode(b["obs"], b["affordance"])
    assert cond.shape == (4, pol.cfg.global_cond_dim)
    aff = None if variant == "dp3" else b["affordance"]
    r = pol.predict(b["obs"], aff, seed=0)
    cfg = pol.cfg
    assert r.action.shape == (4, cfg.n_action, 9) and r.action_full.shape == (4, cfg.horizon, 9)
    assert torch.equal(r.action, r.action_full[:, cfg.n_obs - 1 : cfg.n_obs - 1 + cfg.n_action])
    # un-normalized back into the data's range (clip_sample keeps a0 in [-1, 1])
    lo, hi = ds.arrays["action"].min(0).values, ds.arrays["action"].max(0).values
    assert (r.action_full >= lo - 1e-4).all() and (r.action_full <= hi + 1e-4).all()


def test_affordance_variants_need_affordance(zarr_path):
    pol, ds = _policy(zarr_path, "contact")
    b = ds.batch(torch.arange(2))
    with pytest.raises(ValueError, match="needs affordance"):
        pol.predict(b["obs"], None, seed=0)


def test_encoder_affordance_same_for_all_obs_steps():
    cfg = tiny_config("afforddp")
    enc = ObservationEncoder(cfg).eval()
    pc, st = torch.randn(3, cfg.n_obs, 50, 3), torch.randn(3, cfg.n_obs, 16)
    c, tr = torch.randn(3, 3), torch.randn(3, 8, 3)
    f = enc(pc, st, c, tr).reshape(3, cfg.n_obs, -1)
    aff_part = f[..., cfg.point_feat + cfg.state_feat :]
    assert torch.equal(aff_part[:, 0], aff_part[:, 1])
    assert f.shape[-1] == cfg.obs_feat_dim


def test_temporal_conv_fast_path_matches_stock():
    for cin, cout, k, T, B in [(9, 32, 5, 16, 1), (256, 128, 1, 4, 2), (128, 128, 5, 8, 1), (128, 128, 5, 8, 64)]:
        m = TemporalConv(cin, cout, k, padding=k // 2)
        x = torch.randn(B, cin, T)
        torch.testing.assert_close(m(x), torch.nn.Conv1d.forward(m, x), atol=1e-5, rtol=1e-5)


def test_unet_precomputed_film_matches():
    net = ConditionalUnet1D(9, 20, (32, 64), 16, 5, 8).eval()
    x, g = torch.randn(2, 8, 9), torch.randn(2, 20)
    with torch.no_grad():
        a = net(x, 7, g)
        b = net(x, None, None, film=net.film(torch.tensor([7, 7]), g))
    torch.testing.assert_close(a, b)


@pytest.mark.parametrize("eta", [0.0, 1.0])
def test_ddim_sampler_matches_diffusers(zarr_path, eta):
    pol, ds = _policy(zarr_path)
    pol.eval()
    b = ds.batch(torch.arange(3))
    guidance = None if eta == 0 else GuidanceConfig(enabled=False)
    ours = pol.predict(b["obs"], b["affordance"], guidance=guidance, seed=5).action_full
    sched = pol.scheduler
    sched.set_timesteps(pol.cfg.inference_steps)
    g = torch.Generator().manual_seed(5)
    with torch.no_grad():
        cond = pol.encode(b["obs"], b["affordance"])
        x = torch.randn((3, pol.cfg.horizon, 9), generator=g)
        for t in sched.timesteps:
            eps = pol.unet(x, t, cond)
            z = torch.randn(x.shape, generator=g) if eta > 0 else None
            x = sched.step(eps, t, x, eta=eta, variance_noise=z).prev_sample
    ref = pol.normalizer.unnormalize("action", x)
    torch.testing.assert_close(ours, ref, atol=2e-4, rtol=1e-4)


def test_predict_deterministic_for_a_seed(zarr_path):
    pol, ds = _policy(zarr_path)
    b = ds.batch(torch.arange(2))
    g = GuidanceConfig(theta=0.2)
    for guidance in (None, g):
        r1 = pol.predict(b["obs"], b["affordance"], guidance=guidance, generator=torch.Generator().manual_seed(3))
        r2 = pol.predict(b["obs"], b["affordance"], guidance=guidance, generator=torch.Generator().manual_seed(3))
        r3 = pol.predict(b["obs"], b["affordance"], guidance=guidance, seed=4)
        assert torch.equal(r1.action_full, r2.action_full)
        assert not torch.equal(r1.action_full, r3.action_full)
    assert pol.training  # predict restores the mode


def test_trace_fields(zarr_path):
    pol, ds = _policy(zarr_path)
    b = ds.batch(torch.arange(2))
    S, T = pol.cfg.inference_steps, pol.cfg.horizon
    r = pol.predict(b["obs"], b["affordance"], guidance=GuidanceConfig(theta=0.3), seed=0, return_trace=True)
    tr = r.trace
    assert tr.samples.shape == (S + 1, 2, T, 9) and tr.x0.shape == (S, 2, T, 9)
    assert tr.tcp.shape == (S + 1, 2, T, 3) and tr.tcp_x0.shape == (S, 2, T, 3)
    assert tr.dist.shape == tr.active.shape == (S, 2, T) and tr.active.dtype == torch.bool
    assert tr.loss.shape == tr.grad_norm.shape == (S, 2)
    assert tr.timesteps.tolist() == sorted(tr.timesteps.tolist(), reverse=True) and tr.sigma[-1] == 0
    assert torch.equal(tr.samples[-1], r.action_full)
    assert not tr.guided[-1]  # sigma = 0 on the last step: nothing to guide
    # active steps are exactly those within theta of the contact point
    assert torch.equal(tr.active[:-1], tr.dist[:-1] < 0.3)
    # the gradient is non-zero exactly on guided steps with something active
    has = tr.active.any(-1) & tr.guided[:, None]
    assert torch.equal(tr.grad_norm > 0, has)
    plain = pol.predict(b["obs"], b["affordance"], seed=0, return_trace=True).trace
    assert not plain.active.any() and torch.isfinite(plain.dist).all()


def test_predict_accepts_unbatched_numpy(zarr_path):
    pol, ds = _policy(zarr_path)
    item = ds[3]
    obs = {k: v.numpy() for k, v in item["obs"].items()}
    aff = {k: v.numpy() for k, v in item["affordance"].items()}
    r = pol.predict(obs, aff, seed=2)
    b = ds.batch(torch.tensor([3]))
    ref = pol.predict(b["obs"], b["affordance"], seed=2)
    assert r.action.shape == (1, pol.cfg.n_action, 9)
    assert torch.equal(r.action, ref.action)
    with pytest.raises(ValueError, match="observation steps"):
        pol.predict({"point_cloud": obs["point_cloud"][:1], "state": obs["state"][:1]}, aff)


def test_configs_without_prediction_type_load_as_epsilon():
    """Checkpoints written before ``prediction_type`` existed were all epsilon-prediction networks."""
    from afford_studio.policy.config import PolicyConfig, preset

    old = preset("cpu").to_dict()
    del old["prediction_type"]
    assert PolicyConfig.from_dict(old).prediction_type == "epsilon"
    assert preset("cpu").prediction_type == "sample" and preset("paper").prediction_type == "epsilon"
    with pytest.raises(ValueError, match="prediction_type"):
        preset("cpu", prediction_type="v_prediction")
