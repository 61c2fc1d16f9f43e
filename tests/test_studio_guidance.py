"""The guidance debugger's numbers: the active-step count of guided vs unguided sampling.

Unguided sampling (``GuidanceConfig(enabled=False)``, the studio's blue paths) must report 0 active rows, and
with the same draws guided and unguided samples must be bit-identical up to the first denoising iteration on
which guidance acted, and differ from that iteration on."""

from __future__ import annotations

import pytest
import torch

from afford_studio.data.dataset import WindowDataset
from afford_studio.policy.config import GuidanceConfig, tiny_config
from afford_studio.policy.policy import AffordancePolicy
from afford_studio.policy.synthetic import write_synthetic_zarr
from afford_studio.robot.torch_fk import tcp_positions


@pytest.fixture(scope="module")
def policy_batch(tmp_path_factory):
    path = write_synthetic_zarr(tmp_path_factory.mktemp("studio-guid") / "syn.zarr", n_episodes=2, n_points=64, seed=3)
    cfg = tiny_config("afforddp")
    ds = WindowDataset(path, cfg.horizon, cfg.n_obs, cfg.n_action, cfg.n_points)
    torch.manual_seed(2)
    pol = AffordancePolicy(cfg)
    pol.fit_normalizer(ds.arrays)
    pol.eval()
    return pol, ds.batch(torch.arange(0, 30, 10))  # 3 windows


def _sample(pol, b, g, contact):
    aff = dict(b["affordance"], contact=contact)
    return pol.predict(b["obs"], aff, guidance=g, generator=torch.Generator().manual_seed(11), return_trace=True)


def _contact_near_unguided(pol, b):
    """A contact 3 cm from the unguided path's horizon step 6 (so some rows fall inside a 10 cm gate)."""
    probe = _sample(pol, b, GuidanceConfig(enabled=False), b["affordance"]["contact"])
    return tcp_positions(probe.action_full)[:, 6] + torch.tensor([0.0, 0.03, 0.0])


@pytest.mark.parametrize("first_step", [0, 4])
def test_unguided_reports_no_active_step_and_samples_differ_exactly_from_the_first_active_step(policy_batch, first_step):
    pol, b = policy_batch
    c = _contact_near_unguided(pol, b)
    un = _sample(pol, b, GuidanceConfig(theta=0.5, enabled=False), c)
    gu = _sample(pol, b, GuidanceConfig(theta=0.5, rate=1.0, first_step=first_step), c)
    # the count the studio shows: unguided acted nowhere, although its rows are just as near c
    assert int(un.trace.active.sum()) == 0
    assert bool((un.trace.dist < 0.5).any())
    acted = gu.trace.active.flatten(1).any(1)  # (S,) iterations where guidance changed the update
    assert bool(acted.any()) and not bool(acted[:first_step].any())
    first = int(torch.nonzero(acted)[0])
    # samples[i] is the sample before iteration i; iteration `first` is the first to use the guided update
    for i in range(gu.trace.samples.shape[0]):
        same = torch.equal(gu.trace.samples[i], un.trace.samples[i])
        assert same == (i <= first), (i, first)
    assert not torch.equal(gu.action_full, un.action_full)


def test_no_active_step_means_bit_identical(policy_batch):
    pol, b = policy_batch
    c = _contact_near_unguided(pol, b)
    un = _sample(pol, b, GuidanceConfig(theta=0.5, enabled=False), c)
    gu = _sample(pol, b, GuidanceConfig(theta=1e-5, rate=1.0), c)  # nothing within theta
    assert int(gu.trace.active.sum()) == 0 and int(un.trace.active.sum()) == 0
    assert torch.equal(gu.trace.samples, un.trace.samples)
    assert torch.equal(gu.action_full, un.action_full)
