"""The affordance-centric layout: contact frame, ball crop, TCP action space through IK."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from afford_studio.data.dataset import WindowDataset
from afford_studio.policy.config import GuidanceConfig, preset, tiny_config
from afford_studio.policy.guidance import x0_gradient
from afford_studio.policy.layout import ALIGNED_STATE_DIM, CONTACT_STATE_DIM, Layout, aligned_rotation, ball_crop
from afford_studio.policy.policy import AffordancePolicy
from afford_studio.policy.synthetic import write_synthetic_zarr
from afford_studio.policy.train import train_policy
from afford_studio.robot.panda import READY_Q, Panda
from afford_studio.robot.state import joints_from_tcp_actions, rot6d, rot_from_6d, tcp_actions

CENTRIC = dict(frame="contact", action_space="tcp", crop_radius=0.3)
ALIGNED = dict(CENTRIC, frame="aligned")


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return write_synthetic_zarr(tmp_path_factory.mktemp("layout") / "syn.zarr", n_episodes=3, n_points=96, seed=4)


def _fitted(store, layout: dict):
    """An untrained tiny policy of ``layout`` with its normalizer fitted on ``store``, and the dataset."""
    cfg = tiny_config("afforddp", **layout, scene_points=96)
    ds = WindowDataset(store, cfg.horizon, cfg.n_obs, cfg.n_action, cfg.input_points)
    torch.manual_seed(0)
    pol = AffordancePolicy(cfg)
    pol.fit_normalizer(ds.arrays)
    pol.eval()
    return pol, ds


@pytest.fixture(scope="module")
def centric(store):
    return _fitted(store, CENTRIC)


def test_ball_crop_keeps_inside_points_in_order_and_repeats_them():
    pc = torch.tensor([[[1.0, 0, 0], [0.1, 0, 0], [0, 2, 0], [0, 0.2, 0], [0, 0, 0.05]]])  # (1, 5, 3)
    out = ball_crop(pc, 0.5, 4)
    assert out.shape == (1, 4, 3)
    torch.testing.assert_close(out[0], pc[0, [1, 3, 4, 1]])  # inside ones first, in order, then cycled
    far = torch.full((1, 5, 3), 9.0)
    torch.testing.assert_close(ball_crop(far, 0.5, 3), far[:, :3])  # nothing inside: the first points


def test_rot6d_round_trip_and_tcp_actions_through_ik():
    panda = Panda()
    Q = np.tile(READY_Q, (8, 1))
    Q[:, 0] += np.linspace(0.0, 0.3, 8)
    Q[:, 3] += np.linspace(0.0, 0.25, 8)
    Q[:, 7:] = np.linspace(0.04, 0.01, 8)[:, None]
    A = tcp_actions(Q, panda)  # (8, 10)
    R = np.stack([panda.fk(q)[:3, :3] for q in Q])
    np.testing.assert_allclose(rot_from_6d(rot6d(R)), R, atol=1e-12)
    np.testing.assert_allclose(A[:, 9], Q[:, 7] + Q[:, 8])
    J = joints_from_tcp_actions(A, Q[0], panda)  # chained IK
    B = tcp_actions(J, panda)
    np.testing.assert_allclose(B[:, :3], A[:, :3], atol=1e-3)  # within a millimetre
    np.testing.assert_allclose(B[:, 3:9], A[:, 3:9], atol=5e-3)
    np.testing.assert_allclose(J[:, 7], Q[:, 7], atol=1e-9)
    assert np.all(J[:, :7] >= panda.lower[:7] - 1e-9) and np.all(J[:, :7] <= panda.upper[:7] + 1e-9)


def test_contact_frame_policy_is_translation_invariant(centric):
    """Shift the whole scene (cloud, TCP, contact, trajectory) by d: the network sees the same inputs, so
    the predicted TCP path shifts by exactly d and its rotation and width do not change."""
    pol, ds = centric
    b = ds.batch(torch.tensor([3]))
    d = torch.tensor([0.04, -0.07, 0.18])
    obs = {k: v.clone() for k, v in b["obs"].items()}
    aff = {k: v.clone() for k, v in b["affordance"].items()}
    moved_obs = dict(point_cloud=obs["point_cloud"] + d, state=obs["state"].clone())
    moved_obs["state"][..., 9:12] += d
    moved_aff = dict(contact=aff["contact"] + d, trajectory=aff["trajectory"] + d)
    torch.testing.assert_close(pol.encode(obs, aff), pol.encode(moved_obs, moved_aff))
    a = pol.predict(obs, aff, seed=3)
    m = pol.predict(moved_obs, moved_aff, seed=3)
    torch.testing.assert_close(m.native[..., :3], a.native[..., :3] + d, atol=1e-5, rtol=0)
    torch.testing.assert_close(m.native[..., 3:], a.native[..., 3:], atol=1e-6, rtol=0)
    assert a.action_full.shape == (1, pol.cfg.horizon, 9)  # joint targets for the runner
    # the joints reach the native TCP targets
    got = tcp_actions(a.action_full[0].double().numpy())
    np.testing.assert_allclose(got[:, :3], a.native[0, :, :3].double().numpy(), atol=2e-3)


def test_world_frame_world_state_and_contact_state_layouts():
    lay = Layout("contact", "tcp", 0.3, 64)
    assert (lay.state_dim, lay.action_dim) == (CONTACT_STATE_DIM, 10)
    st = torch.arange(16.0)[None]
    c = torch.tensor([[1.0, 2.0, 3.0]])
    out = lay.state(st, c)
    torch.testing.assert_close(out[0], torch.tensor([8.0, 8.0, 8.0, 12, 13, 14, 15, 7, 8]))
    assert Layout().state(st, c) is st and Layout().action_dim == 9


def test_guidance_in_tcp_space_matches_autograd_and_acts_only_when_active(centric):
    pol, ds = centric
    b = ds.batch(torch.arange(0, 40, 10))
    contact = b["affordance"]["contact"]
    a0 = pol.normalizer.normalize("action", pol.layout.actions_in(b["action"], contact))
    g = GuidanceConfig(theta=0.5)
    grad, gate = x0_gradient(a0, pol.normalizer, contact, g, layout=pol.layout)
    with torch.enable_grad():
        leaf = a0.detach().requires_grad_(True)
        from afford_studio.policy.guidance import gated_contact_loss

        gl = gated_contact_loss(leaf, pol.normalizer, contact, g, layout=pol.layout)
        (ref,) = torch.autograd.grad(gl.loss.sum(), leaf)
    assert bool(gate.active.any())
    torch.testing.assert_close(grad, ref, atol=1e-3, rtol=1e-3)  # float64 closed form vs float32 autograd
    assert torch.all(grad[..., 3:] == 0)  # only the position is pulled toward c
    # the gate's TCP is the predicted position plus c
    torch.testing.assert_close(gate.tcp, pol.normalizer.unnormalize("action", a0)[..., :3] + contact[:, None], atol=1e-5,
                               rtol=0)
    obs, aff = b["obs"], b["affordance"]
    on = pol.predict(obs, aff, guidance=GuidanceConfig(theta=1.0), seed=5, return_trace=True)
    off = pol.predict(obs, aff, guidance=GuidanceConfig(enabled=False), seed=5, return_trace=True)
    assert bool(on.trace.active.any()) and not bool(off.trace.active.any())
    assert not torch.equal(on.native, off.native)
    none = pol.predict(obs, aff, guidance=GuidanceConfig(theta=0.0), seed=5, return_trace=True)
    torch.testing.assert_close(none.native, off.native, rtol=0, atol=0)  # nothing in the gate: bit-identical


def test_layout_validation():
    with pytest.raises(ValueError, match="frame='contact' needs a contact point"):
        preset("cpu", "dp3", layout="centric")
    with pytest.raises(ValueError, match="frame='aligned' needs a trajectory"):
        preset("cpu", "contact", layout="aligned")
    with pytest.raises(ValueError, match="crop_radius needs a contact-centred frame"):
        tiny_config("afforddp", crop_radius=0.3)
    with pytest.raises(ValueError, match="unknown layout"):
        preset("cpu", "afforddp", layout="sideways")
    cfg = preset("cpu", "afforddp", layout="centric")
    assert (cfg.frame, cfg.action_space, cfg.crop_radius) == ("contact", "tcp", 0.3)


def test_centric_training_run_saves_and_reloads(store, tmp_path):
    from afford_studio.policy import load_policy

    cfg = tiny_config("afforddp", **CENTRIC, max_steps=3, checkpoint_every=3)
    res = train_policy(cfg, store, tmp_path / "run", progress=False)
    pol = load_policy(tmp_path / "run", device="cpu")
    assert pol.cfg.scene_points == 96 and pol.cfg.input_points == 96  # crops from the store's whole clouds
    assert (pol.cfg.frame, pol.cfg.action_space) == ("contact", "tcp") and res.step == 3
    ds = WindowDataset(store, cfg.horizon, cfg.n_obs, cfg.n_action, pol.cfg.input_points)
    b = ds.batch(torch.tensor([0]))
    out = pol.predict(b["obs"], b["affordance"], seed=0)
    assert out.action.shape == (1, cfg.n_action, 9) and torch.isfinite(out.action).all()


# ---------------------------------------------------------------------------------------------- aligned frame
def _door_arc(c: np.ndarray, hinge: np.ndarray, axis: np.ndarray, n: int = 8) -> np.ndarray:
    """(n, 3) path of the point ``c`` turning 50 degrees about the line through ``hinge`` along ``axis``."""
    from scipy.spatial.transform import Rotation

    angles = np.linspace(0.0, np.deg2rad(50.0), n)
    return np.stack([hinge + Rotation.from_rotvec(axis * a).apply(c - hinge) for a in angles])


def test_aligned_frame_makes_doors_hinged_on_any_side_alike():
    """A door facing the robot (-x) hinged at its left, right, top or bottom edge: in the aligned frame its
    opening arc is one and the same path, the hinge axis is the frame's z in every case, and a drawer's
    straight pull gets a frame whose y is the world's up axis."""
    c = np.array([0.7, 0.0, 0.5])
    arcs = {  # hinge 0.3 m from the handle; sign of the axis so that the door swings out (-x)
        "left": _door_arc(c, c + [0, 0.3, 0], np.array([0, 0, -1.0])),
        "right": _door_arc(c, c + [0, -0.3, 0], np.array([0, 0, 1.0])),
        "top": _door_arc(c, c + [0, 0, 0.3], np.array([0, 1.0, 0])),
        "bottom": _door_arc(c, c + [0, 0, -0.3], np.array([0, -1.0, 0])),
    }
    ct = torch.tensor(c)[None]
    local = {}
    for side, arc in arcs.items():
        tr = torch.tensor(arc)[None]
        R = aligned_rotation(ct, tr)[0]
        torch.testing.assert_close(R.T @ R, torch.eye(3, dtype=R.dtype), atol=1e-12, rtol=0)
        assert torch.det(R) > 0.999
        assert R[0, 0] < -0.9  # x: out of the door, toward the robot
        local[side] = ((tr - ct[:, None]) @ R)[0]
        hinge_axis = {"left": [0, 0, -1.0], "right": [0, 0, 1.0], "top": [0, 1.0, 0], "bottom": [0, -1.0, 0]}[side]
        assert abs(float(R[:, 2] @ torch.tensor(hinge_axis, dtype=R.dtype))) > 0.99  # z along the hinge
    for side in ("right", "top", "bottom"):
        torch.testing.assert_close(local[side], local["left"], atol=1e-9, rtol=0)
    drawer = torch.tensor(c + np.linspace(0, 1, 8)[:, None] * [-0.2, 0, 0])[None]
    R = aligned_rotation(ct, drawer)[0]
    torch.testing.assert_close(R[:, 1], torch.tensor([0, 0, 1.0], dtype=R.dtype), atol=1e-12, rtol=0)


@pytest.fixture(scope="module")
def aligned(store):
    return _fitted(store, ALIGNED)


def _quat_wxyz(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(R).as_quat()
    q = np.array([w, x, y, z])
    return q if q[0] >= 0 else -q


def test_aligned_policy_is_invariant_to_moving_and_turning_the_scene(aligned):
    """Turn the whole scene (cloud, TCP pose, contact, trajectory) by a rotation Q about any point and move
    it: the network sees the same inputs, so the predicted TCP path turns and moves with it (positions by
    Q and the shift, the 6D rotation columns by Q) and the finger width stays."""
    from afford_studio.policy.layout import quat_to_matrix

    pol, ds = aligned
    assert pol.layout.state_dim == ALIGNED_STATE_DIM == pol.cfg.net_state_dim
    b = ds.batch(torch.tensor([5]))
    from scipy.spatial.transform import Rotation

    Q = torch.tensor(Rotation.from_rotvec([0.3, -0.5, 1.1]).as_matrix(), dtype=torch.float32)
    d = torch.tensor([0.04, -0.07, 0.18])
    move = lambda v: v @ Q.T + d  # noqa: E731  world points (..., 3)
    obs = {k: v.clone() for k, v in b["obs"].items()}
    aff = {k: v.clone() for k, v in b["affordance"].items()}
    st = obs["state"].clone()
    st[..., 9:12] = move(st[..., 9:12])
    Rt = quat_to_matrix(obs["state"][..., 12:16]).double().numpy()  # (1, n_obs, 3, 3)
    turned = np.einsum("ij,bnjk->bnik", Q.double().numpy(), Rt)
    st[..., 12:16] = torch.tensor(np.stack([[_quat_wxyz(r) for r in row] for row in turned]), dtype=st.dtype)
    moved_obs = dict(point_cloud=move(obs["point_cloud"]), state=st)
    # a door's arc: the synthetic pulls are straight, and a straight pull's frame takes the world's up as y
    c = aff["contact"][0].double().numpy()
    aff["trajectory"] = torch.tensor(_door_arc(c, c + [0, 0.3, 0], np.array([0, 0, -1.0])), dtype=torch.float32)[None]
    moved_aff = dict(contact=move(aff["contact"]), trajectory=move(aff["trajectory"]))
    torch.testing.assert_close(pol.encode(obs, aff), pol.encode(moved_obs, moved_aff), atol=1e-4, rtol=1e-4)
    a = pol.predict(obs, aff, seed=3).native
    m = pol.predict(moved_obs, moved_aff, seed=3).native
    torch.testing.assert_close(m[..., :3], move(a[..., :3]), atol=1e-4, rtol=0)
    torch.testing.assert_close(m[..., 3:6], a[..., 3:6] @ Q.T, atol=1e-4, rtol=0)
    torch.testing.assert_close(m[..., 6:9], a[..., 6:9] @ Q.T, atol=1e-4, rtol=0)
    torch.testing.assert_close(m[..., 9], a[..., 9], atol=1e-5, rtol=0)


def test_aligned_actions_round_trip_and_guidance_matches_autograd(aligned):
    """Joint targets -> aligned-frame TCP actions -> world actions gives the FK poses back, and the
    closed-form guidance gradient in the turned frame equals autograd's."""
    pol, ds = aligned
    lay = pol.layout
    b = ds.batch(torch.arange(0, 40, 10))
    c, tr = b["affordance"]["contact"], b["affordance"]["trajectory"]
    rot = lay.rotation(c, tr)
    inside = lay.actions_in(b["action"], c, rot)
    world = tcp_actions(b["action"].reshape(-1, 9).double().numpy()).reshape(*inside.shape)
    torch.testing.assert_close(lay.actions_out(inside, c, rot).double(), torch.tensor(world), atol=1e-5, rtol=0)
    a0 = pol.normalizer.normalize("action", inside)
    g = GuidanceConfig(theta=0.5)
    grad, gate = x0_gradient(a0, pol.normalizer, c, g, layout=lay, rot=rot)
    from afford_studio.policy.guidance import x0_gradient_autograd

    ref, gate2 = x0_gradient_autograd(a0, pol.normalizer, c, g, layout=lay, rot=rot)
    assert bool(gate.active.any())
    torch.testing.assert_close(gate.tcp, gate2.tcp, atol=1e-5, rtol=0)
    torch.testing.assert_close(grad, ref, atol=1e-3, rtol=1e-3)
    assert torch.all(grad[..., 3:] == 0)


@pytest.mark.parametrize("layout,cues", [("aligned_up", "up"), ("aligned_world", "up+base")])
def test_aligned_state_with_world_cues_adds_up_axis_and_base_offset_in_the_frame(store, layout, cues):
    """``--layout aligned_up / aligned_world``: the aligned state plus the world's up axis (and the base's
    offset from c), read in the frame; the first 11 values are the aligned layout's; predict runs."""
    from afford_studio.policy.layout import WORLD_CUES_DIM

    cfg = preset("cpu", "afforddp", layout=layout)
    assert (cfg.frame, cfg.world_cues, cfg.net_state_dim) == ("aligned", cues, ALIGNED_STATE_DIM + WORLD_CUES_DIM[cues])
    with pytest.raises(ValueError, match="world_cues needs frame='aligned'"):
        tiny_config("afforddp", **CENTRIC, world_cues=cues)
    with pytest.raises(ValueError, match="world_cues must be"):
        tiny_config("afforddp", **ALIGNED, world_cues="gravity")
    pol, ds = _fitted(store, dict(ALIGNED, world_cues=cues))
    b = ds.batch(torch.tensor([5]))
    c = b["affordance"]["contact"]  # (1, 3)
    c0 = c[0].double().numpy()
    traj = torch.tensor(_door_arc(c0, c0 + [0, 0.3, 0], np.array([0, 0, -1.0])), dtype=torch.float32)[None]
    rot = aligned_rotation(c, traj)  # (1, 3, 3)
    st = b["obs"]["state"]  # (1, n_obs, 16)
    plain = Layout.of(tiny_config("afforddp", **ALIGNED)).state(st, c[:, None], rot[:, None])
    got = pol.layout.state(st, c[:, None], rot[:, None])
    assert got.shape[-1] == ALIGNED_STATE_DIM + WORLD_CUES_DIM[cues]
    torch.testing.assert_close(got[..., :ALIGNED_STATE_DIM], plain)
    R = rot[0].double().numpy()
    for k in range(st.shape[1]):
        np.testing.assert_allclose(got[0, k, 11:14].double().numpy(), R.T @ [0, 0, 1.0], atol=1e-6)
        if cues == "up+base":
            np.testing.assert_allclose(got[0, k, 14:17].double().numpy(), R.T @ -c0, atol=1e-6)
    out = pol.predict(b["obs"], dict(b["affordance"], trajectory=traj), seed=1)
    assert out.native.shape[-1] == 10 and torch.isfinite(out.native).all()


def _quarter_about(x: np.ndarray) -> np.ndarray:
    """The rotation by +90 degrees about the unit axis ``x`` (v -> (x.v) x + x cross v)."""
    K = np.array([[0, -x[2], x[1]], [x[2], 0, -x[0]], [-x[1], x[0], 0]])
    return np.outer(x, x) + K


def test_matrix_to_quat_round_trips_with_the_states_sign():
    from scipy.spatial.transform import Rotation

    from afford_studio.policy.layout import matrix_to_quat, quat_to_matrix

    R = torch.tensor(Rotation.random(200, random_state=1).as_matrix())
    q = matrix_to_quat(R)
    torch.testing.assert_close(quat_to_matrix(q), R, atol=1e-9, rtol=0)
    assert bool((q[:, 0] >= 0).all())
    want = torch.tensor(np.stack([_quat_wxyz(r) for r in R.numpy()]))
    torch.testing.assert_close(q, want, atol=1e-9, rtol=0)


def test_handle_roll_turns_an_upright_bar_onto_a_level_one(centric):
    """With ``handle_roll`` a contact-frame policy sees a drawer whose bar stands upright exactly as the same
    drawer turned a quarter about the pull with its bar level: the same network inputs, and the predicted TCP
    path turned by that quarter (so the fingers close across the upright bar). A level bar, or no detected
    bar, leaves the frame as it is."""
    pol, ds = centric
    b = ds.batch(torch.tensor([5]))
    obs = {k: v.clone() for k, v in b["obs"].items()}
    aff = {k: v.clone() for k, v in b["affordance"].items()}
    c = aff["contact"][0].double().numpy()
    tr = aff["trajectory"][0].double().numpy()
    x = (tr[1] - tr[0]) / np.linalg.norm(tr[1] - tr[0])
    level = np.cross([0.0, 0.0, 1.0], x)
    level /= np.linalg.norm(level)
    Q = _quarter_about(x)
    Qt = torch.tensor(Q, dtype=torch.float32)
    ct = torch.tensor(c, dtype=torch.float32)
    move = lambda v: (v - ct) @ Qt.T + ct  # noqa: E731  the scene turned about the pull through c
    from afford_studio.policy.layout import quat_to_matrix

    st = obs["state"].clone()
    st[..., 9:12] = move(st[..., 9:12])
    turned = np.einsum("ij,bnjk->bnik", Q, quat_to_matrix(obs["state"][..., 12:16]).double().numpy())
    st[..., 12:16] = torch.tensor(np.stack([[_quat_wxyz(r) for r in row] for row in turned]), dtype=st.dtype)
    up_obs = dict(point_cloud=move(obs["point_cloud"]), state=st)
    up_aff = dict(contact=aff["contact"], trajectory=move(aff["trajectory"]),
                  handle_axis=torch.tensor(Q @ level, dtype=torch.float32)[None])
    level_aff = dict(aff, handle_axis=torch.tensor(level, dtype=torch.float32)[None])
    plain = pol.encode(obs, aff)
    try:
        pol.set_handle_roll(True)
        torch.testing.assert_close(pol.encode(obs, level_aff), plain, atol=0, rtol=0)  # level bar: no turn
        torch.testing.assert_close(pol.encode(up_obs, up_aff), plain, atol=1e-4, rtol=1e-4)
        a = pol.predict(obs, level_aff, seed=3).native
        m = pol.predict(up_obs, up_aff, seed=3).native
    finally:
        pol.set_handle_roll(False)
    torch.testing.assert_close(m[..., :3], move(a[..., :3]), atol=1e-4, rtol=0)
    torch.testing.assert_close(m[..., 3:6], a[..., 3:6] @ Qt.T, atol=1e-4, rtol=0)
    torch.testing.assert_close(m[..., 9], a[..., 9], atol=1e-5, rtol=0)
    # without the roll the upright scene is another input
    assert not torch.allclose(pol.encode(up_obs, up_aff), plain, atol=1e-3)


def test_handle_roll_is_refused_outside_the_contact_frame(store):
    pol, _ = _fitted(store, ALIGNED)
    with pytest.raises(ValueError, match="handle_roll needs frame='contact', got 'aligned'"):
        pol.set_handle_roll(True)
    assert pol.layout.handle_roll is False and pol.cfg.handle_roll is False


def test_policy_affordance_stacks_handle_axes_with_zeros_where_missing():
    from afford_studio.eval.controllers import policy_affordance
    from afford_studio.policy.layout import handle_roll_rotation

    tr = np.stack([np.zeros(3), [-0.1, 0, 0]] * 4)[:8]
    a = {"contact": np.zeros(3), "trajectory": tr}
    out = policy_affordance([a, dict(a, handle_axis=np.array([0.0, 0.0, 1.0]))])
    assert out["handle_axis"].tolist() == [[0, 0, 0], [0, 0, 1]]
    R = handle_roll_rotation(torch.tensor(out["trajectory"], dtype=torch.float64), torch.tensor(out["handle_axis"], dtype=torch.float64))
    torch.testing.assert_close(R[0], torch.eye(3, dtype=torch.float64))  # no axis: never turned
    assert abs(float(R[1, 2, 1])) == 1.0  # the upright bar: a quarter turn about the pull
    assert "handle_axis" not in policy_affordance([a])
