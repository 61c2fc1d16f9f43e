"""The executor's quarter turn for handle bars that lie across their door's hinge (``eval.controllers.BarRoll``)."""

import numpy as np

from afford_studio.eval.controllers import BarRoll
from afford_studio.robot.panda import READY_Q, thread_panda
from afford_studio.robot.state import joints_from_tcp_actions, quat_wxyz, rot6d


def side_door(c=(0.6, 0.0, 0.5), radius=0.3):
    """A side-hinged door's contact and path: a quarter circle about a vertical axis ``radius`` to its +y."""
    c = np.asarray(c)
    foot = c + np.array([0.0, radius, 0.0])
    ang = np.linspace(0.05, 0.6, 8)
    tau = np.stack([foot + radius * np.array([-np.sin(a), -np.cos(a), 0.0]) for a in ang])
    return c, tau


def test_turn_only_for_a_bar_across_the_hinge():
    c, tau = side_door()
    roll = BarRoll()
    roll.reset({"contact": c, "trajectory": tau, "handle_axis": np.array([0.0, 1.0, 0.0])})  # horizontal bar
    assert roll.turn is not None and roll.info["turned"] and roll.info["bar_to_hinge_deg"] > 85
    roll.reset({"contact": c, "trajectory": tau, "handle_axis": np.array([0.0, 0.1, 1.0])})  # vertical bar
    assert roll.turn is None and not roll.info["turned"]
    roll.reset({"contact": c, "trajectory": tau})  # no detected bar
    assert roll.turn is None and roll.info == {"skipped": "no detected handle bar"}
    drawer = c + np.linspace(0.02, 0.2, 8)[:, None] * np.array([-1.0, 0.0, 0.0])
    roll.reset({"contact": c, "trajectory": drawer, "handle_axis": np.array([0.0, 1.0, 0.0])})
    assert roll.turn is None and roll.info == {"skipped": "no hinge"}
    roll.reset(None)
    assert roll.turn is None and roll.info == {}


def test_turned_execution_and_the_state_shown_back():
    panda = thread_panda()
    T0 = panda.fk(READY_Q)
    native = np.tile(np.concatenate([T0[:3, 3], rot6d(T0[:3, :3]), [0.08]]), (4, 1))  # (4, 10) hold the pose
    state = np.concatenate([READY_Q, T0[:3, 3], quat_wxyz(T0[:3, :3])])
    full = joints_from_tcp_actions(native, READY_Q, panda)
    c, tau = side_door()
    roll = BarRoll()
    roll.reset({"contact": c, "trajectory": tau, "handle_axis": np.array([0.0, 0.1, 1.0])})
    same, info = roll.joints(native, state, {}, full)
    assert same is full and roll.observed(state) is state  # inactive: the plain execution, untouched
    assert info == {"posture": {"roll": roll.info}} and roll.joints(native, state, {}, full)[1] == {}  # once
    roll.reset({"contact": c, "trajectory": tau, "handle_axis": np.array([0.0, 1.0, 0.0])})
    q, _ = roll.joints(native, state, {}, full)
    T = panda.fk(q[-1])
    np.testing.assert_allclose(T[:3, 3], T0[:3, 3], atol=2e-3)  # the TCP stays where it was told
    np.testing.assert_allclose(T[:3, :3], T0[:3, :3] @ roll.turn, atol=5e-3)  # turned a quarter about its z
    np.testing.assert_allclose(abs(T[:3, 2] @ T0[:3, 2]), 1.0, atol=1e-4)  # the approach axis is kept
    from afford_studio.robot.state import tcp_from_state

    np.testing.assert_allclose(tcp_from_state(state), T0, atol=1e-6)  # the state's TCP pose read back
    # the state of the turned TCP, shown back, is the state the policy commanded
    turned = np.concatenate([q[-1], T[:3, 3], quat_wxyz(T[:3, :3])])
    back = roll.observed(turned)
    assert np.allclose(back[12:16], state[12:16], atol=5e-3) or np.allclose(back[12:16], -state[12:16], atol=5e-3)
    np.testing.assert_allclose(back[:12], turned[:12])


def test_aligned_frame_checkpoints_execute_through_the_turn():
    """The plain executor (posture "off") of an aligned-frame TCP checkpoint is ``BarRoll``; a contact-frame
    one gets none, and an explicit posture replaces it."""
    from afford_studio.eval.controllers import GraspPitch, PolicyController
    from afford_studio.policy.config import PolicyConfig
    from afford_studio.policy.policy import AffordancePolicy

    def controller(frame, posture="off"):
        cfg = PolicyConfig(variant="afforddp", action_space="tcp", frame=frame, n_points=64, scene_points=128,
                           down_dims=(16, 32), horizon=16, n_obs=2, n_action=8)
        return PolicyController(AffordancePolicy(cfg), posture=posture)

    assert isinstance(controller("aligned").posture, BarRoll)
    assert controller("contact").posture is None
    assert isinstance(controller("aligned", "pitch").posture, GraspPitch)


def test_transfer_says_when_the_hinge_was_read_across_the_bar():
    from types import SimpleNamespace

    from afford_studio.affordance.pipeline import TransferResult

    c, tau = side_door()
    res = SimpleNamespace(tau=tau, c3d=c, info={"articulation": {"hinge": "across_bar"}})
    assert TransferResult.motion_text(res).startswith("a turn about an upright hinge (side-hinged door) (its hinge read")
    res.info = {"articulation": {"arc": True}}
    assert TransferResult.motion_text(res) == "a turn about an upright hinge (side-hinged door)"


def test_transfer_warns_when_the_hinge_edge_of_a_centred_bar_is_a_guess():
    from types import SimpleNamespace

    from afford_studio.affordance.pipeline import TransferResult

    def res(art):
        return SimpleNamespace(info={"articulation": art}, fitness=1.0, part_points=np.zeros((0, 3)),
                               source_part_points=np.zeros((0, 3)))

    (w,) = TransferResult.warnings(res({"hinge": "across_bar", "side_offset": 0.025}))
    assert w.startswith("the bar sits 2 % off its panel's middle: which edge holds the hinge is a guess")
    assert TransferResult.warnings(res({"hinge": "across_bar", "side_offset": 0.2})) == []
    assert TransferResult.warnings(res({"arc": True})) == []
