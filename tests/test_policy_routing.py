"""Routed checkpoints: the motion kind read from a trajectory, ``routes.json`` validation, and a
``RoutedPolicy`` that runs the member the affordance routes to (with that member's own execution rule)."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from afford_studio.affordance.motion import MOTION_KINDS, motion_kind
from afford_studio.policy.checkpoint import CheckpointError, atomic_save_safetensors, policy_metadata
from afford_studio.policy.routing import ROUTES_FILE, ROUTES_FORMAT, RoutedPolicy, member_execution, read_routes


def _arc(axis: np.ndarray, radius: float = 0.4, angle: float = 0.6, n: int = 8,
         centre=(0.6, 0.0, 0.4)) -> tuple[np.ndarray, np.ndarray]:
    """A handle's contact (3,) and path (n, 3) turning ``angle`` about a hinge along ``axis`` through ``centre``."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    r0 = np.cross(axis, [0.3, 0.7, 0.2])
    r0 = radius * r0 / np.linalg.norm(r0)
    pts = []
    for a in np.linspace(0.0, angle, n + 1):
        # Rodrigues: r0 turned by a about axis
        pts.append(r0 * np.cos(a) + np.cross(axis, r0) * np.sin(a) + axis * (axis @ r0) * (1 - np.cos(a)))
    pts = np.asarray(pts) + np.asarray(centre, float)
    return pts[0], pts[1:]


def test_motion_kind_reads_the_hinge_from_the_path():
    c, tau = _arc([0, 0, 1])
    assert motion_kind(tau, c) == "vertical_hinge"
    c, tau = _arc([0, 1, 0])  # a drop-down door: hinge along y
    assert motion_kind(tau, c) == "horizontal_hinge"
    c, tau = _arc([0.5, 0, 1])  # 27 degrees off upright: still a side hinge
    assert motion_kind(tau, c) == "vertical_hinge"
    c, tau = _arc([1, 0, 0.8])  # 51 degrees off upright
    assert motion_kind(tau, c) == "horizontal_hinge"
    line = np.linspace([0.6, 0, 0.4], [0.35, 0.001, 0.4], 8)
    assert motion_kind(line) == "straight"
    assert motion_kind(np.zeros((4, 3))) == "straight"
    assert set(MOTION_KINDS) == {"straight", "vertical_hinge", "horizontal_hinge", "floor_hinge"}
    for bad in (np.zeros((1, 3)), np.zeros((4, 2)), np.full((4, 3), np.nan)):
        with pytest.raises(ValueError, match="trajectory must be finite numbers of shape"):
            motion_kind(bad)


def test_a_lying_hinge_near_the_robot_base_plane_is_a_floor_hinge():
    from afford_studio.affordance.motion import FLOOR_HINGE_HEIGHT, hinge_height, route_kinds

    low = FLOOR_HINGE_HEIGHT - 0.04
    c, tau = _arc([0, 1, 0], radius=0.5, centre=(0.7, 0.1, low))  # a dishwasher-like door hinged low
    assert hinge_height(tau, c) == pytest.approx(low, abs=1e-6)
    assert hinge_height(np.vstack([c, tau])) == pytest.approx(low, abs=1e-6)  # contact = the path's first point
    assert motion_kind(tau, c) == "floor_hinge"
    lowered = np.eye(4)
    lowered[2, 3] = -0.3  # the robot base 0.3 m lower (say, the object on a table): no longer near its floor
    assert hinge_height(tau, c, lowered) == pytest.approx(low + 0.3, abs=1e-6)
    assert motion_kind(tau, c, lowered) == "horizontal_hinge"
    c, tau = _arc([0, 1, 0], centre=(0.6, 0.0, FLOOR_HINGE_HEIGHT + 0.04))  # an oven's door, hinged higher
    assert motion_kind(tau, c) == "horizontal_hinge"
    c, tau = _arc([0, 0, 1], centre=(0.6, 0.0, 0.0))  # an upright hinge is never a floor hinge
    assert motion_kind(tau, c) == "vertical_hinge"
    assert hinge_height(np.linspace([0.6, 0, 0.4], [0.35, 0.001, 0.4], 8)) == float("inf")
    assert route_kinds("floor_hinge") == ["floor_hinge", "horizontal_hinge"]
    assert route_kinds("vertical_hinge") == ["vertical_hinge"]


def _member(folder, action_space: str = "tcp", **kw):
    """A (random-weight) tiny checkpoint written to ``folder``."""
    import torch

    from afford_studio.policy.config import tiny_config
    from afford_studio.policy.policy import AffordancePolicy

    torch.manual_seed(0)
    cfg = tiny_config("afforddp", frame="aligned", action_space=action_space, crop_radius=0.3, world_cues="up",
                      **kw)
    pol = AffordancePolicy(cfg)
    folder.mkdir(parents=True, exist_ok=True)
    atomic_save_safetensors(folder / "policy.safetensors", dict(pol.state_dict()), policy_metadata(cfg, 0))
    return folder


def _routed(tmp_path, routes=None, **member_kw):
    ck = _member(tmp_path / "ck")
    _member(ck / "vertical_hinge", "path", **member_kw)
    (ck / ROUTES_FILE).write_text(json.dumps({"format": ROUTES_FORMAT,
                                              "routes": routes or {"vertical_hinge": "vertical_hinge"}}))
    return ck


def test_read_routes_refuses_what_is_not_a_subfolder_route(tmp_path):
    ck = _routed(tmp_path)
    assert read_routes(ck) == {"vertical_hinge": (ck / "vertical_hinge").resolve()}
    assert read_routes(ck / "vertical_hinge") == {}  # no routes.json: a plain checkpoint
    f = ck / ROUTES_FILE
    (tmp_path / "outside").mkdir()
    os.symlink(tmp_path / "outside", ck / "escape")
    cases = [
        ({"format": "other/1", "routes": {"vertical_hinge": "vertical_hinge"}}, "format is 'other/1'"),
        ({"format": ROUTES_FORMAT, "routes": {}}, "routes must be a non-empty object"),
        ({"format": ROUTES_FORMAT, "routes": {"sideways": "vertical_hinge"}}, "unknown motion kind 'sideways'"),
        ({"format": ROUTES_FORMAT, "routes": {"vertical_hinge": "../x"}}, "must name a subfolder"),
        ({"format": ROUTES_FORMAT, "routes": {"vertical_hinge": str(ck)}}, "must name a subfolder"),
        ({"format": ROUTES_FORMAT, "routes": {"vertical_hinge": "escape"}}, "outside"),
        ({"format": ROUTES_FORMAT, "routes": {"vertical_hinge": "missing"}}, "which is not a folder"),
        ({"routes": {}}, "format"),
    ]
    for doc, msg in cases:
        f.write_text(json.dumps(doc))
        with pytest.raises(CheckpointError, match=msg) as e:
            read_routes(ck)
        assert str(f) in str(e.value)


def test_routed_checkpoint_runs_the_member_its_affordance_routes_to(tmp_path):
    from afford_studio.eval.controllers import PolicyController, load_checkpoint
    from afford_studio.policy.config import ExecutionConfig, GuidanceConfig
    from afford_studio.policy.path import DEFAULT_PROGRESS

    ck = _routed(tmp_path)
    pol = load_checkpoint(str(ck))
    assert isinstance(pol, RoutedPolicy) and pol.cfg.action_space == "tcp"
    assert pol.members["vertical_hinge"].cfg.action_space == "path"
    side, drop = _arc([0, 0, 1]), _arc([0, 1, 0])
    aff = lambda c, t: {"contact": c[None].astype(np.float32), "trajectory": t[None].astype(np.float32)}  # noqa: E731
    assert pol.route(aff(*side)) == "vertical_hinge" and pol.member(aff(*side)) is pol.members["vertical_hinge"]
    assert pol.route(aff(*drop)) is None and pol.member(aff(*drop)) is pol.default
    assert pol.member(None) is pol.default
    mixed = {"contact": np.stack([side[0], drop[0]]), "trajectory": np.stack([side[1], drop[1]])}
    with pytest.raises(ValueError, match="route to different members"):
        pol.route(mixed)

    # the same call as the member's own: the routed output is the member's, bit for bit
    g = GuidanceConfig(enabled=True)
    rng = np.random.default_rng(0)
    obs = {"point_cloud": rng.normal(0.6, 0.1, (1, 2, 64, 3)).astype(np.float32),
           "state": rng.normal(0, 0.3, (1, 2, 16)).astype(np.float32)}
    for a, member, rule in ((aff(*side), pol.members["vertical_hinge"], DEFAULT_PROGRESS), (aff(*drop), pol.default, 0.0)):
        got = pol.predict(obs, a, guidance=g, seed=3)
        want = member.predict(obs, a, guidance=g, execution=ExecutionConfig(path_progress=rule), seed=3)
        assert np.array_equal(got.action_full.numpy(), want.action_full.numpy())
    assert member_execution(pol.default.cfg, ExecutionConfig(path_progress=0.01)).path_progress == 0.0
    assert member_execution(pol.members["vertical_hinge"].cfg, ExecutionConfig(path_progress=0.01)).path_progress == 0.01
    assert member_execution(pol.default.cfg, None) == ExecutionConfig()

    # the studio's Samples tab says which member drew the samples (nothing for a one-policy checkpoint)
    from web_panels.samples_panel import policy_member_text

    assert "**vertical_hinge** member (path actions)" in policy_member_text(pol, *side)
    assert "**default** member (tcp actions)" in policy_member_text(pol, *drop)
    assert policy_member_text(pol.default, *side) == ""

    # a rollout controller records the route at reset and batches episodes by it
    ctrl = PolicyController(pol, g)
    ctrl.reset(None, {"contact": side[0], "trajectory": side[1]}, 0)
    assert ctrl.route == "vertical_hinge"
    assert ctrl.batch_key({"contact": side[0], "trajectory": side[1]}) != ctrl.batch_key(
        {"contact": drop[0], "trajectory": drop[1]})


def test_a_floor_hinge_runs_its_own_member_or_falls_back_to_the_lying_hinge_member(tmp_path):
    from afford_studio.eval.controllers import load_checkpoint

    ck = _routed(tmp_path, {"vertical_hinge": "vertical_hinge", "horizontal_hinge": "drop"})
    _member(ck / "drop")
    floor = _arc([0, 1, 0], radius=0.5, centre=(0.7, 0.0, 0.04))
    oven = _arc([0, 1, 0], centre=(0.6, 0.0, 0.3))
    aff = lambda c, t: {"contact": c[None], "trajectory": t[None]}  # noqa: E731
    pol = load_checkpoint(str(ck))
    assert pol.route(aff(*floor)) == "horizontal_hinge" and pol.route(aff(*oven)) == "horizontal_hinge"
    raised = np.eye(4)
    raised[2, 3] = -0.2  # measured from a base 0.2 m lower, the same door is hinged 0.24 m up
    assert pol.route(aff(*floor), raised) == "horizontal_hinge"

    (ck / ROUTES_FILE).write_text(json.dumps({"format": ROUTES_FORMAT, "routes": {
        "vertical_hinge": "vertical_hinge", "floor_hinge": "drop"}}))
    pol = load_checkpoint(str(ck))
    assert pol.route(aff(*floor)) == "floor_hinge" and pol.member(aff(*floor)) is pol.members["floor_hinge"]
    assert pol.route(aff(*oven)) is None and pol.member(aff(*oven)) is pol.default  # no lying-hinge member
    assert pol.route(aff(*floor), raised) is None
    with pytest.raises(ValueError, match="route to different members"):
        pol.route({"contact": np.stack([floor[0], oven[0]]), "trajectory": np.stack([floor[1], oven[1]])})


def test_members_must_observe_alike(tmp_path):
    from afford_studio.eval.controllers import load_checkpoint

    ck = _routed(tmp_path, n_obs=3)
    with pytest.raises(CheckpointError, match="member 'vertical_hinge' has n_obs = 3, the default 2"):
        load_checkpoint(str(ck))


def test_route_command_composes_a_checked_routed_checkpoint(tmp_path, capsys):
    import dataclasses

    from afford_studio.cli import main
    from afford_studio.eval.controllers import load_checkpoint
    from afford_studio.policy.config import tiny_config
    from tests.test_fuzz_checkpoint import make_run
    from tests.test_robustness_cli import _refused

    a, cfg, _ = make_run(tmp_path / "a")
    b, _, _ = make_run(tmp_path / "b", dataclasses.replace(cfg, frame="aligned", action_space="path", crop_radius=0.3,
                                                           world_cues="up"))
    out = tmp_path / "routed"
    main(["route", "--default", str(a), "--vertical-hinge", str(b), "--out", str(out)])
    assert sorted(p.name for p in out.iterdir()) == ["policy.json", "policy.safetensors", "routes.json", "vertical_hinge"]
    pol = load_checkpoint(str(out))
    assert isinstance(pol, RoutedPolicy) and pol.members["vertical_hinge"].cfg.action_space == "path"
    main(["route", "--default", str(a), "--vertical-hinge", str(b), "--floor-hinge", str(b), "--out", str(tmp_path / "r3")])
    assert read_routes(tmp_path / "r3") == {k: (tmp_path / "r3" / k).resolve() for k in ("vertical_hinge", "floor_hinge")}
    # refusals: one line, exit 2, nothing written
    _refused(["route", "--default", a, "--vertical-hinge", b, "--out", out], capsys, "exists; a routed checkpoint")
    _refused(["route", "--default", a, "--out", tmp_path / "x"], capsys, "name at least one member", root=tmp_path)
    _refused(["route", "--default", a, "--vertical-hinge", tmp_path / "nope", "--out", tmp_path / "x"], capsys,
             "policy.safetensors is not a regular file", root=tmp_path)
    c, _, _ = make_run(tmp_path / "c", tiny_config(n_obs=3))
    _refused(["route", "--default", a, "--straight", c, "--out", tmp_path / "x"], capsys,
             "member 'straight' has n_obs = 3", root=tmp_path)


def test_the_motion_in_words_the_transfer_tab_shows():
    from afford_studio.affordance.motion import describe_motion

    c, tau = _arc([0, 0, 1])
    assert describe_motion(tau, c) == "a turn about an upright hinge (side-hinged door)"
    c, tau = _arc([0, 1, 0])
    assert describe_motion(tau, c) == "a turn about a lying hinge (drop-down door)"
    c, tau = _arc([0, 1, 0], centre=(0.6, 0.0, 0.03))
    assert describe_motion(tau, c) == "a turn about a lying hinge near the floor (drop-down door hinged low)"
    assert describe_motion(np.linspace([0.6, 0, 0.4], [0.35, 0, 0.4], 8)) == "a straight pull"
    assert describe_motion(np.zeros((1, 3))).startswith("unknown")
