"""Path actions: TCP targets in coordinates along the transferred trajectory (``policy/path.py``)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from afford_studio.data.dataset import WindowDataset
from afford_studio.policy import path as P
from afford_studio.policy.config import GuidanceConfig, tiny_config
from afford_studio.policy.guidance import x0_gradient, x0_gradient_autograd
from afford_studio.policy.layout import Layout, quat_to_matrix
from afford_studio.policy.layouts import get_layout
from afford_studio.policy.policy import AffordancePolicy
from afford_studio.policy.synthetic import write_synthetic_zarr
from afford_studio.robot.state import tcp_actions


def _arc(radius: float, angle: float = 1.2, n: int = 24) -> torch.Tensor:
    """A door handle's path in the aligned frame: from the origin along +x, bending towards +y about a hinge
    at (0, radius) (B = 1, L = n)."""
    t = torch.linspace(0.0, angle, n, dtype=torch.float64)
    return torch.stack([radius * torch.sin(t), radius * (1 - torch.cos(t)), torch.zeros_like(t)], -1)[None]


def _rz(a: float) -> torch.Tensor:
    c, s = np.cos(a), np.sin(a)
    return torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)


def _held(tau_radius: float, angles, offset=(0.0, 0.0, 0.01), grip=None) -> torch.Tensor:
    """Aligned-frame TCP actions (1, T, 10) of a gripper holding a door of ``tau_radius`` at door angles
    ``angles``: on the arc (plus ``offset`` in the door's frame), turned with the door, closed."""
    grip = _rz(0.3) if grip is None else grip
    rows = []
    for a in angles:
        Rd = _rz(a)
        p = torch.tensor([tau_radius * np.sin(a), tau_radius * (1 - np.cos(a)), 0.0], dtype=torch.float64)
        p = p + Rd @ torch.tensor(offset, dtype=torch.float64)
        R = Rd @ grip
        rows.append(torch.cat([p, R[:, 0], R[:, 1], torch.zeros(1, dtype=torch.float64)]))
    return torch.stack(rows)[None]


def test_holding_doors_of_any_radius_is_one_action_apart_from_the_arc_length():
    """A gripper turning with the door it holds: offset and rotation in path coordinates are the same at
    every door angle and for hinge radii 0.15 and 0.6 m; s is the handle's arc length r * angle."""
    angles = np.linspace(0.0, 0.5, 6)
    outs = []
    for r in (0.15, 0.6):
        a = P.encode(_held(r, angles), _arc(r, n=40))
        assert a.shape == (1, 6, P.PATH_ACTION_DIM)
        np.testing.assert_allclose(a[0, :, 0].numpy(), r * angles, atol=2e-3 * r + 1e-4)
        outs.append(a[0, :, 1:])
    for o in outs:  # the same relative offset and rotation at every angle (the polyline's chords: mm, 1e-3)
        torch.testing.assert_close(o, outs[0][:1].expand_as(o), atol=2e-3, rtol=0)
    torch.testing.assert_close(outs[0], outs[1], atol=2e-3, rtol=0)


def test_encode_then_decode_gives_the_actions_back_open_or_closed_and_beyond_the_ends():
    g = torch.Generator().manual_seed(0)
    tau = _arc(0.35)
    a = torch.rand(1, 16, 10, generator=g, dtype=torch.float64) * 0.6 - 0.2
    a[0, :8, 9] = 0.08  # open: s = 0
    a[0, 8:, 9] = torch.linspace(0.0, 0.05, 8, dtype=torch.float64)  # closed, then through the gate
    enc = P.encode(a, tau)
    assert torch.all(enc[0, :8, 0] == 0)
    torch.testing.assert_close(P.decode(enc, tau), a, atol=1e-10, rtol=0)
    # beyond the ends the path goes on along the end segments, its heading held
    path = P.Path(tau)
    end = float(path.S[0, -1])
    q = torch.zeros(1, 2, 11, dtype=torch.float64)
    q[0, :, 0] = torch.tensor([-0.1, end + 0.1])
    q[0, :, 4], q[0, :, 8] = 1.0, 1.0  # no offset, the rotation of the path's frame itself
    out = P.decode(q, tau)[0]
    t0 = (tau[0, 1] - tau[0, 0]) / (tau[0, 1] - tau[0, 0]).norm()
    t1 = (tau[0, -1] - tau[0, -2]) / (tau[0, -1] - tau[0, -2]).norm()
    torch.testing.assert_close(out[0, :3], tau[0, 0] - 0.1 * t0)
    torch.testing.assert_close(out[1, :3], tau[0, -1] + 0.1 * t1)
    torch.testing.assert_close(out[1, 3:5], torch.stack([torch.cos(torch.tensor(1.2)), torch.sin(torch.tensor(1.2))]).double())


def test_a_straight_pull_is_the_aligned_action_shifted_along_x():
    tau = torch.zeros(1, 10, 3, dtype=torch.float64)
    tau[0, :, 0] = torch.linspace(0, 0.3, 10, dtype=torch.float64)
    a = torch.zeros(1, 1, 10, dtype=torch.float64)
    a[0, 0, :3] = torch.tensor([0.12, 0.01, -0.02])
    a[0, 0, 3:9] = torch.tensor([1.0, 0, 0, 0, 1, 0])
    enc = P.encode(a, tau)[0, 0]
    torch.testing.assert_close(enc[:4], torch.tensor([0.12, 0.0, 0.01, -0.02], dtype=torch.float64))
    torch.testing.assert_close(enc[4:10], a[0, 0, 3:9])


def test_decode_keeps_leading_axes_and_a_short_path_is_refused():
    tau = torch.cat([_arc(0.3), _arc(0.5)])  # B = 2
    a = torch.rand(3, 2, 4, 11, dtype=torch.float64)
    out = P.decode(a, tau)
    assert out.shape == (3, 2, 4, 10)
    torch.testing.assert_close(out[1], P.decode(a[1], tau))
    with pytest.raises(ValueError, match=r"\(B, L >= 2, 3\)"):
        P.Path(torch.zeros(1, 1, 3))


@pytest.fixture(scope="module")
def path_policy(tmp_path_factory):
    store = write_synthetic_zarr(tmp_path_factory.mktemp("path") / "syn.zarr", n_episodes=3, n_points=96, seed=4)
    cfg = tiny_config("afforddp", **get_layout("path_up").overrides(), scene_points=96)
    ds = WindowDataset(store, cfg.horizon, cfg.n_obs, cfg.n_action, cfg.input_points)
    torch.manual_seed(0)
    pol = AffordancePolicy(cfg)
    pol.fit_normalizer(ds.arrays)
    return pol.eval(), ds


def test_path_layout_round_trips_joint_targets_and_its_guidance_gradient_matches_autograd(path_policy):
    pol, ds = path_policy
    lay = pol.layout
    assert lay.action_dim == P.PATH_ACTION_DIM and pol.cfg.net_action_dim == P.PATH_ACTION_DIM
    b = ds.batch(torch.arange(0, 40, 10))
    c, tr = b["affordance"]["contact"], b["affordance"]["trajectory"]
    rot = lay.rotation(c, tr)
    inside = lay.actions_in(b["action"], c, rot, tr)
    world = tcp_actions(b["action"].reshape(-1, 9).double().numpy()).reshape(*inside.shape[:2], 10)
    torch.testing.assert_close(lay.actions_out(inside, c, rot, tr).double(), torch.tensor(world), atol=1e-5, rtol=0)
    a0 = pol.normalizer.normalize("action", inside)
    g = GuidanceConfig(theta=0.5)
    grad, gate = x0_gradient(a0, pol.normalizer, c, g, layout=lay, rot=rot, traj=tr)
    ref, gate2 = x0_gradient_autograd(a0, pol.normalizer, c, g, layout=lay, rot=rot, traj=tr)
    assert bool(gate.active.any())
    torch.testing.assert_close(gate.tcp, gate2.tcp, atol=1e-5, rtol=0)
    torch.testing.assert_close(grad, ref, atol=1e-3, rtol=1e-3)


def test_path_policy_predicts_world_tcp_actions_and_joint_targets(path_policy):
    pol, ds = path_policy
    b = ds.batch(torch.arange(0, 2))
    res = pol.predict(b["obs"], b["affordance"], seed=1, guidance=GuidanceConfig(), return_trace=True)
    assert res.native.shape[-1] == 10 and res.action.shape[-1] == 9
    assert torch.isfinite(res.action).all() and res.trace.tcp.shape[-1] == 3
    R = quat_to_matrix(b["obs"]["state"][:, -1, 12:16])
    assert torch.isfinite(R).all()


def test_path_actions_need_the_aligned_frame():
    with pytest.raises(ValueError, match="action_space='path' reads actions along the trajectory in the aligned frame"):
        tiny_config("afforddp", frame="contact", action_space="path", crop_radius=0.3)
    with pytest.raises(ValueError, match="path actions need the contact, the trajectory"):
        Layout(frame="aligned", action_space="path").actions_out(torch.zeros(1, 2, 11), torch.zeros(1, 3), None)


def test_headings_unwrap_past_a_half_turn_and_a_repeated_point_keeps_its_predecessors():
    t = torch.linspace(0.0, 4.0, 30, dtype=torch.float64)  # more than a half turn: atan2 wraps at pi
    tau = torch.stack([0.2 * torch.sin(t), 0.2 * (1 - torch.cos(t)), torch.zeros_like(t)], -1)
    tau = torch.cat([tau[:5], tau[4:5], tau[5:]])[None]  # point 4 twice: a zero-length segment
    phi = P.Path(tau).phi[0]
    assert phi[4] == phi[3]
    steps = torch.diff(torch.cat([phi[:4], phi[5:]]))
    torch.testing.assert_close(steps, torch.full_like(steps, 4.0 / 29), atol=1e-9, rtol=0)


def test_advance_held_moves_only_held_closed_rows_after_now_along_the_path():
    tau = _arc(0.4)
    a = torch.zeros(3, 6, P.PATH_ACTION_DIM, dtype=torch.float64)
    a[..., 10] = 0.0  # commanded closed
    a[2, :, 10] = 0.08  # batch row 2 commands open
    a[1, 4, 0] = 0.5  # already further along than the floor: kept
    tcp = P.Path(tau).point(torch.tensor([[0.1]], dtype=torch.float64))[0].expand(3, 3)  # the TCP at s = 0.1
    widths = torch.tensor([[0.03, 0.03], [0.03, 0.0301], [0.03, 0.03]], dtype=torch.float64)
    out = P.advance_held(a, tau.expand(3, -1, -1), tcp, widths, start=1, rate=0.01)
    torch.testing.assert_close(out[0, :, 0], torch.tensor([0.0, 0.11, 0.12, 0.13, 0.14, 0.15], dtype=torch.float64))
    assert out[1, 4, 0] == 0.5 and out[1, 3, 0] > 0.12
    assert torch.equal(out[2], a[2]) and torch.equal(out[:, :, 1:], a[:, :, 1:])
    opening = widths.clone()
    opening[0] = torch.tensor([0.03, 0.04])  # fingers moving: not holding yet
    assert torch.equal(P.advance_held(a, tau.expand(3, -1, -1), tcp, opening, 1, 0.01)[0], a[0])
    empty = torch.full_like(widths, 0.001)  # closed on nothing: the handle was lost
    assert torch.equal(P.advance_held(a, tau.expand(3, -1, -1), tcp, empty, 1, 0.01), a)


@pytest.mark.parametrize("argv,message", [
    (["--path-progress", "0.2"], "--path-progress: must be in [0, 0.05] metres per control step, got 0.2"),
    (["--path-progress", "0.004"], "this checkpoint was not trained with path actions"),
])
def test_eval_refuses_path_progress_in_one_line(tmp_path, capsys, argv, message):
    import json

    from afford_studio.cli import main

    ck = tmp_path / "ck"
    ck.mkdir()
    (ck / "policy.json").write_text(json.dumps({"config": {"variant": "afforddp", "action_space": "tcp"}}))
    with pytest.raises(SystemExit) as ex:
        main(["eval", "--task", "OpenDoor", "--checkpoint", str(ck), "--episodes", "1", *argv])
    err = capsys.readouterr().err
    assert ex.value.code == 2 and message in err and len(err.strip().splitlines()) == 1, err


def test_a_path_checkpoint_runs_with_the_default_progress_unless_told_otherwise():
    from afford_studio.eval.controllers import execution_for
    from afford_studio.eval.episode import PolicySource
    from afford_studio.policy.config import ExecutionConfig

    path_cfg = tiny_config("afforddp", **get_layout("path_up").overrides())
    tcp_cfg = tiny_config("afforddp", **get_layout("aligned_up").overrides())
    on = dict(kind="checkpoint", path="x", guidance="on")
    assert execution_for(path_cfg, PolicySource(**on)).path_progress == P.DEFAULT_PROGRESS
    assert execution_for(path_cfg, PolicySource(**on, path_progress=0.0)).path_progress == 0.0
    assert execution_for(path_cfg, PolicySource(**on, path_progress=0.01)).path_progress == 0.01
    assert execution_for(tcp_cfg, PolicySource(**on)).path_progress == 0.0
    with pytest.raises(ValueError, match="ExecutionConfig.path_progress must be in"):
        ExecutionConfig(path_progress=0.2)


def test_the_path_action_space_reads_the_held_gripper_from_the_raw_state(path_policy):
    """``PathActions.advance_held`` takes the TCP and the finger widths from the observed state and the path
    from the world-frame trajectory; a TCP-action policy refuses the progress floor."""
    pol, ds = path_policy
    b = ds.batch(torch.arange(0, 1))
    c, tr = b["affordance"]["contact"].double(), b["affordance"]["trajectory"].double()
    lay = pol.layout
    rot = lay.rotation(c, tr).double()
    tau = (tr - c[:, None]) @ rot
    tcp_local = P.Path(tau).point(torch.tensor([[0.05]], dtype=torch.float64))[:, 0]  # (1, 3) at s = 0.05
    state = b["obs"]["state"].double().clone()
    state[:, :, 9:12] = c + (rot @ tcp_local[..., None])[..., 0]
    state[:, :, 7:9] = 0.01  # holding something 2 cm thick, fingers still
    a = torch.zeros(1, 6, P.PATH_ACTION_DIM, dtype=torch.float64)
    out = lay.actions.advance_held(a, state, c, rot, tr, 1, 0.01)
    torch.testing.assert_close(out, P.advance_held(a, tau, tcp_local, torch.full((1, 2), 0.02, dtype=torch.float64),
                                                   1, 0.01))
    torch.testing.assert_close(out[0, 1:, 0], 0.05 + 0.01 * torch.arange(1, 6, dtype=torch.float64), atol=1e-6, rtol=0)
    tcp_pol = AffordancePolicy(tiny_config("afforddp", **get_layout("aligned_up").overrides()))
    with pytest.raises(ValueError, match="path_progress needs a path-action checkpoint"):
        tcp_pol._advance_held(a, state, c, rot, tr, 0.01)
