"""Post-contact turn guidance (``GuidanceConfig.turn``): tau's tangent heading along a door's arc, the
approach heading of TCP actions, the term's gradient (x0 path against autograd), that a step down the
gradient makes a chunk turn with tau, identity with the option off, and the refusals."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from afford_studio.data.dataset import WindowDataset
from afford_studio.policy.config import GuidanceConfig, tiny_config
from afford_studio.policy.guidance import (approach_heading, tangent_heading, turn_term, x0_gradient,
                                           x0_gradient_autograd)
from afford_studio.policy.policy import AffordancePolicy
from afford_studio.policy.synthetic import write_synthetic_zarr
from afford_studio.robot.state import rot6d

ALIGNED = dict(frame="aligned", action_space="tcp", crop_radius=0.3)
OPEN_WIDTH = 0.05


def _arc(radius=0.5, turn=1.2, n=8, start=0.0):
    """A door handle's path (1, n, 3): a horizontal arc of ``radius`` about the origin, ``turn`` rad long."""
    a = start + np.linspace(0.0, turn, n)
    return np.stack([radius * np.cos(a), radius * np.sin(a), np.full(n, 0.4)], -1)[None], a


def test_tangent_heading_follows_a_door_arc():
    poly, ang = _arc()
    # points on the arc between waypoints (slightly off it, radially): the tangent is the angle + 90 degrees
    q = np.linspace(0.15, 1.05, 7)
    pts = np.stack([0.51 * np.cos(q), 0.51 * np.sin(q), np.full(7, 0.42)], -1)[None]
    h = tangent_heading(pts, poly)
    np.testing.assert_allclose(h[0], q + math.pi / 2, atol=0.03)
    # monotone, and unwrapped across +-pi
    poly2, _ = _arc(start=math.pi - 0.6)
    q2 = math.pi - 0.6 + np.linspace(0.2, 1.0, 5)
    h2 = tangent_heading(np.stack([0.5 * np.cos(q2), 0.5 * np.sin(q2), np.full(5, 0.4)], -1)[None], poly2)
    assert np.all(np.diff(h2[0]) > 0) and np.ptp(h2[0]) < 1.0


def test_approach_heading_reads_the_hand_z_axis():
    for yaw in (-2.5, -0.3, 0.0, 0.7, 3.0):
        c, s = math.cos(yaw), math.sin(yaw)
        Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
        R = Rz @ np.array([[0, 0, 1.0], [0, 1.0, 0], [-1.0, 0, 0]])  # hand z along the world's x, turned by yaw
        a = torch.zeros(10, dtype=torch.float64)
        a[3:9] = torch.from_numpy(rot6d(R))
        got = float(approach_heading(a))
        assert math.isclose(math.atan2(math.sin(got - yaw), math.cos(got - yaw)), 0.0, abs_tol=1e-9)


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    store = write_synthetic_zarr(tmp_path_factory.mktemp("turn") / "syn.zarr", n_episodes=2, n_points=96, seed=3)
    cfg = tiny_config("afforddp", **ALIGNED, scene_points=96)
    ds = WindowDataset(store, cfg.horizon, cfg.n_obs, cfg.n_action, cfg.input_points)
    torch.manual_seed(0)
    pol = AffordancePolicy(cfg)
    pol.fit_normalizer(ds.arrays)
    return pol.eval(), ds.batch(torch.arange(0, 40, 10))


def _holding_chunk(pol, b, rate=2.0):
    """A batch's clean actions, edited so that every row holds the handle on an arc tau while the gripper turns
    ``rate`` times as fast as tau's tangent (the wide-door failure): normalized a0, contact, frame, tau."""
    c = b["affordance"]["contact"].double()
    B, T = b["action"].shape[:2]
    poly, ang = _arc(n=8)
    tau = torch.from_numpy(np.repeat(poly, B, 0) + (c.numpy()[:, None] - poly[:, :1]))  # starts at each contact
    rot = pol.layout.rotation(c, tau)
    s = np.linspace(0.0, 0.6, T)  # arc angle of each row
    world = np.zeros((B, T, 10))
    for i in range(B):
        for h in range(T):
            p = c.numpy()[i] + 0.5 * np.array([math.cos(s[h]) - 1.0, math.sin(s[h]), 0.0])
            yaw = rate * s[h]
            cz, sz = math.cos(yaw), math.sin(yaw)
            R = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1.0]]) @ np.array([[0, 0, 1.0], [0, 1.0, 0], [-1.0, 0, 0]])
            world[i, h, :3], world[i, h, 3:9], world[i, h, 9] = p, rot6d(R), 0.02
    w = torch.from_numpy(world)
    local = torch.cat([w[..., :3] - c[:, None], w[..., 3:]], -1)
    from afford_studio.policy.layout import _turn

    local = _turn(local, rot, inverse=True)
    a0 = pol.normalizer.normalize("action", local.float())
    return a0, c.float(), rot.float(), tau.float()


def test_turn_gradient_matches_autograd_and_turns_the_chunk_with_tau(fitted):
    pol, b = fitted
    a0, c, rot, tau = _holding_chunk(pol, b)
    cfg = GuidanceConfig(theta=0.0, turn=True, traj_theta=0.05, open_width=OPEN_WIDTH)
    g1, gate1 = x0_gradient(a0, pol.normalizer, c, cfg, layout=pol.layout, rot=rot, traj=tau)
    g2, gate2 = x0_gradient_autograd(a0, pol.normalizer, c, cfg, layout=pol.layout, rot=rot, traj=tau)
    assert g1 is not None and g2 is not None
    assert torch.equal(gate1.traj_active, gate2.traj_active)
    assert gate1.traj_active[:, 1:].all() and not gate1.traj_active[:, 0].any()  # row 0 is the reference
    torch.testing.assert_close(g1, g2, rtol=1e-4, atol=1e-6)
    assert torch.all(g1[..., :3] == 0) and torch.all(g1[..., 9] == 0)  # the rotation columns only
    # the gripper turns twice as fast as tau: a small step down the gradient lowers the loss
    loss0 = float(gate1.loss.sum())
    assert loss0 > 0.1 * 0.3
    step = a0 - 0.05 * g1 / g1.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    _, gate3 = x0_gradient(step, pol.normalizer, c, cfg, layout=pol.layout, rot=rot, traj=tau, need_grad=False)
    assert float(gate3.loss.sum()) < loss0
    # a chunk that turns exactly with tau has (nearly) no turn loss
    a_ok, *_ = _holding_chunk(pol, b, rate=1.0)
    _, gate_ok = x0_gradient(a_ok, pol.normalizer, c, cfg, layout=pol.layout, rot=rot, traj=tau, need_grad=False)
    assert float(gate_ok.loss.sum()) < 0.05 * loss0


def test_turn_off_is_the_trajectory_guidance_exactly(fitted):
    pol, b = fitted
    a0, c, rot, tau = _holding_chunk(pol, b)
    base = GuidanceConfig(theta=0.05, trajectory=True, traj_theta=0.05, open_width=OPEN_WIDTH)
    g0, gate0 = x0_gradient(a0, pol.normalizer, c, base, layout=pol.layout, rot=rot, traj=tau)
    with_turn = GuidanceConfig(theta=0.05, trajectory=True, turn=True, traj_theta=0.05, open_width=OPEN_WIDTH)
    g1, gate1 = x0_gradient(a0, pol.normalizer, c, with_turn, layout=pol.layout, rot=rot, traj=tau)
    assert torch.equal(g0[..., :3], g1[..., :3]) and not torch.equal(g0, g1)
    # open gripper: nothing is held, the turn term is shut and adds nothing
    opened = a0.clone()
    opened[..., 9] = pol.normalizer.normalize("action", torch.full_like(a0, 0.08))[..., 9]
    _, shut = x0_gradient(opened, pol.normalizer, c, with_turn, layout=pol.layout, rot=rot, traj=tau)
    assert not shut.traj_active.any()


def test_turn_term_wraps_the_angle(fitted):
    pol, b = fitted
    a0, c, rot, tau = _holding_chunk(pol, b, rate=1.0)
    q = pol.normalizer.unnormalize("action", a0).double()
    gate = np.ones(q.shape[:2], dtype=bool)
    loss, g = turn_term(q, c.double(), rot.double(), tau, gate, GuidanceConfig(turn=True), pol.layout)
    assert not g[:, 0].any() and torch.all(loss < 0.01)


def test_turn_guidance_refusals(tmp_path):
    store = write_synthetic_zarr(tmp_path / "j.zarr", n_episodes=1, n_points=64, seed=1)
    cfg = tiny_config("afforddp", scene_points=64)  # the paper's joint actions
    ds = WindowDataset(store, cfg.horizon, cfg.n_obs, cfg.n_action, cfg.input_points)
    pol = AffordancePolicy(cfg)
    pol.fit_normalizer(ds.arrays)
    b = ds.batch(torch.arange(0, 2))
    with pytest.raises(ValueError, match="turn guidance reads the gripper's rotation from TCP actions"):
        pol.predict(b["obs"], b["affordance"], guidance=GuidanceConfig(turn=True))
    with pytest.raises(ValueError, match="turn_weight must be a finite number > 0"):
        GuidanceConfig(turn=True, turn_weight=float("nan")).validate(16, 10)


def test_eval_option_reaches_the_guidance_config(tmp_path):
    import json

    from afford_studio.errors import UsageError
    from afford_studio.eval.commands import resolve_source
    from afford_studio.eval.controllers import guidance_for

    tcp, joint = tmp_path / "tcp", tmp_path / "joint"
    for d, space in ((tcp, "tcp"), (joint, "joint")):
        d.mkdir()
        (d / "policy.json").write_text(json.dumps({"variant": "afforddp", "action_space": space}))
    cfg = tiny_config("afforddp", **ALIGNED)
    src = resolve_source("checkpoint", str(tcp), "afforddp", "default", guidance_turn="guide")
    g = guidance_for(cfg, src)
    assert (g.enabled, g.turn, g.trajectory) == (True, True, False) and "turn guide" in src.label
    g = guidance_for(cfg, resolve_source("checkpoint", str(tcp), "afforddp", "default", guidance_turn="project"))
    assert (g.turn, g.turn_project) == (False, True)
    with pytest.raises(UsageError, match="unknown turn mode 'spin'"):
        resolve_source("checkpoint", str(tcp), "afforddp", "default", guidance_turn="spin")
    assert guidance_for(cfg, resolve_source("checkpoint", str(tcp), "afforddp", "default")).turn is False
    with pytest.raises(UsageError, match="turn guidance needs guidance on; this run's guidance is 'off'"):
        resolve_source("checkpoint", str(tcp), "contact_traj", "default", guidance_turn="guide")
    with pytest.raises(UsageError, match="reads the gripper's rotation from TCP actions; this checkpoint predicts joint"):
        resolve_source("checkpoint", str(joint), "afforddp", "default", guidance_turn="project")


def test_project_turn_makes_held_rows_turn_with_tau(fitted):
    from afford_studio.policy.guidance import project_turn, turn_errors

    pol, b = fitted
    a0, c, rot, tau = _holding_chunk(pol, b, rate=2.0)
    world = pol.layout.actions_out(pol.normalizer.unnormalize("action", a0).double(), c.double(), rot.double())
    cfg = GuidanceConfig(turn_project=True, open_width=OPEN_WIDTH)
    err, gate = turn_errors(world, tau.double(), cfg)
    assert gate[:, 1:].all() and np.abs(err[:, -1]).min() > 0.3  # the last row leads tau's turn by ~0.6 rad
    fixed, gate2 = project_turn(world, tau.double(), cfg)
    err2, _ = turn_errors(fixed, tau.double(), cfg)
    np.testing.assert_allclose(err2, 0.0, atol=1e-6)
    assert torch.equal(fixed[..., :3], world[..., :3]) and torch.equal(fixed[..., 9], world[..., 9])
    assert torch.equal(fixed[:, 0], world[:, 0])  # the reference row is left alone
    # open gripper rows are not held: nothing is turned
    opened = world.clone()
    opened[..., 9] = 0.08
    same, shut = project_turn(opened, tau.double(), cfg)
    assert not shut.any() and torch.equal(same, opened)


def test_turn_against_the_actual_pose_now(fitted):
    """With the gripper's pose now as the reference, every held row (row 0 too) is turned against it; a reference
    that is not holding the handle (open fingers) shuts the gate."""
    from afford_studio.policy.guidance import project_turn, turn_errors

    pol, b = fitted
    a0, c, rot, tau = _holding_chunk(pol, b, rate=2.0)
    world = pol.layout.actions_out(pol.normalizer.unnormalize("action", a0).double(), c.double(), rot.double())
    cfg = GuidanceConfig(turn_project=True, open_width=OPEN_WIDTH)
    err_row0, _ = turn_errors(world, tau.double(), cfg)
    err_ref, gate = turn_errors(world, tau.double(), cfg, reference=world[:, 0])
    assert gate.all()
    np.testing.assert_allclose(err_ref[:, 1:], err_row0[:, 1:], atol=1e-9)
    fixed, _ = project_turn(world, tau.double(), cfg, reference=world[:, 3])  # "now" is row 3's pose
    np.testing.assert_allclose(turn_errors(fixed, tau.double(), cfg, reference=world[:, 3])[0], 0.0, atol=1e-6)
    opened = world[:, 3].clone()
    opened[:, 9] = 0.08
    same, shut = project_turn(world, tau.double(), cfg, reference=opened)
    assert not shut.any() and torch.equal(same, world)
