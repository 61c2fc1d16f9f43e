"""Dynamic transfer: ICP recovers a known part rotation; tau_T = R (tau_S - c_S) + c_T puts waypoint 0 on c_T;
articulated transfer flips the hinge side and rescales the arc; circle fit."""

from __future__ import annotations

import numpy as np

from afford_studio.affordance.dynamic import (PORTRAIT_SIDE_HINGE, SIDE_CLEAR_OFFSET, TALL_SIDE_HINGE,
                                              articulated_transfer, bar_offset, fit_circle_3d, hinge_across_bar,
                                              hinge_of, register_parts, transfer_trajectory)
from afford_studio.perception.pointcloud import rotation_about, rotation_angle_deg


def door_part(width=0.4, height=0.5, handle_at=0.16, n=4000, seed=0):
    """A door front (plane x = 0, normal -x) with a vertical bar handle standing 4 cm in front of it."""
    rng = np.random.default_rng(seed)
    y = rng.uniform(-width / 2, width / 2, n)
    z = rng.uniform(-height / 2, height / 2, n)
    panel = np.stack([np.zeros(n), y, z], 1)
    t = rng.uniform(-0.08, 0.08, 400)
    ang = rng.uniform(0, 2 * np.pi, 400)
    bar = np.stack([-0.04 + 0.008 * np.cos(ang), handle_at + 0.008 * np.sin(ang), t], 1)
    post = np.stack([rng.uniform(-0.04, 0, 100), np.full(100, handle_at), rng.choice([-0.07, 0.07], 100)], 1)
    return np.concatenate([panel, bar, post])


def test_icp_recovers_known_rotation_of_a_part():
    src = door_part()
    R = rotation_about([0.2, 0.1, 1.0], np.deg2rad(20))
    t = np.array([0.3, -0.2, 0.1])
    rng = np.random.default_rng(3)
    tgt = (door_part(seed=1) @ R.T + t) + rng.normal(0, 0.001, (len(src), 3))
    res = register_parts(src, tgt, inits=("identity", "pca"))
    err = rotation_angle_deg(res.R @ R.T)
    assert err < 2.0, (err, res.init, res.candidates)
    assert res.fitness > 0.7
    assert abs(res.scale_ratio - 1.0) < 0.05


def test_trajectory_formula_puts_first_waypoint_on_target_contact():
    c_s = np.array([0.6, 0.0, 0.45])
    tau_s = c_s + np.linspace(0, 0.2, 8)[:, None] * np.array([-1.0, 0, 0])
    c_t = np.array([0.7, 0.1, 0.3])
    R = rotation_about([0, 0, 1], np.deg2rad(30))
    tau_t = transfer_trajectory(tau_s, c_s, c_t, R)
    np.testing.assert_allclose(tau_t[0], c_t, atol=1e-12)
    np.testing.assert_allclose(tau_t[-1] - tau_t[0], R @ (tau_s[-1] - tau_s[0]), atol=1e-12)
    # scaled version keeps waypoint 0 too
    np.testing.assert_allclose(transfer_trajectory(tau_s, c_s, c_t, R, 1.7)[0], c_t, atol=1e-12)


def door_arc(c, hinge_dir, radius, n=8, open_deg=50.0, axis=(0, 0, 1.0), back=0.05, normal=(-1.0, 0, 0)):
    """Handle path of a door: hinge ``radius`` from c along ``hinge_dir`` and ``back`` behind the front."""
    foot = c + radius * np.asarray(hinge_dir) - back * np.asarray(normal)
    out = []
    for q in np.linspace(0, np.deg2rad(open_deg), n):
        # opening moves the handle outward (toward +normal)
        sgn = 1.0
        R = rotation_about(axis, sgn * q)
        p = foot + R @ (c - foot)
        if (p - c) @ np.asarray(normal) < -1e-9:  # wrong way round: open the other way
            R = rotation_about(axis, -q)
            p = foot + R @ (c - foot)
        out.append(p)
    return np.array(out)


def test_articulated_transfer_flips_hinge_side_and_rescales():
    n = np.array([-1.0, 0, 0])
    a = np.array([0, 0, 1.0])
    b = np.cross(n, a)
    F = np.stack([a, b, n], 1)
    c_s = np.array([0.6, 0.0, 0.45])
    tau_s = door_arc(c_s, -b, 0.3)  # source hinge on the -b side, radius 0.3
    hs = hinge_of(tau_s, c_s, F)
    assert hs["side"] == -1 and abs(hs["radius"] - 0.3) < 1e-6
    c_t = np.array([0.62, 0.05, 0.40])
    gt = door_arc(c_t, +b, 0.4)  # target: hinge on the +b side, radius 0.4
    ext = {"+a": 0.2, "-a": 0.2, "+b": 0.4, "-b": 0.05}
    tau_t, R, s, info = articulated_transfer(tau_s, c_s, F, c_t, F, ext, mode="arc")
    np.testing.assert_allclose(tau_t[0], c_t, atol=1e-9)
    assert info["target_side"] == 1 and abs(s - 4 / 3) < 1e-6
    assert np.max(np.linalg.norm(tau_t - gt, axis=1)) < 0.01
    # the rigid variant keeps the source radius: right direction, larger error
    tau_r, _, _, _ = articulated_transfer(tau_s, c_s, F, c_t, F, ext, mode="rigid")
    assert np.mean(np.linalg.norm(tau_r - gt, axis=1)) < 0.1
    # linear paths (drawers) follow the rotated normal
    lin = c_s + np.linspace(0, 0.2, 8)[:, None] * n
    Rz = rotation_about([0, 0, 1], np.deg2rad(10))
    tau_l, Rl, _, info = articulated_transfer(lin, c_s, F, c_t, Rz @ F, ext)
    assert not info["arc"]
    np.testing.assert_allclose(tau_l[-1] - tau_l[0], 0.2 * (Rz @ n), atol=1e-9)


def test_horizontal_bar_on_a_tall_panel_turns_about_a_side_hinge():
    """A drop-down source (horizontal bar, hinge along it below) carried onto a tall door with a horizontal bar
    gives the side-hinged arc about the far edge along the bar; onto a wide panel it stays
    a drop-down arc; and a side-hinged source with a horizontal bar carries back onto its own kind."""
    n = np.array([-1.0, 0, 0])
    a = np.array([0, 1.0, 0])  # a horizontal bar
    b = np.cross(n, a)  # = +z: up the panel
    F = np.stack([a, b, n], 1)
    c_s = np.array([0.6, 0.0, 0.45])
    flap = door_arc(c_s, -b, 0.35, axis=a)  # drop-down: hinge 0.35 m below the bar, along it
    c_t = np.array([0.62, 0.05, 0.6])
    # a tall panel: 0.3 wide, 0.5 tall (ratio 1.67); the bar sits 0.22 m from the +a edge, 0.08 from -a
    tall = {"+a": 0.22, "-a": 0.08, "+b": 0.06, "-b": 0.44}
    assert hinge_across_bar(F, tall)
    tau, _, _, info = articulated_transfer(flap, c_s, F, c_t, F, tall, mode="arc")
    assert info["hinge"] == "across_bar"
    np.testing.assert_allclose(tau[0], c_t, atol=1e-9)
    gt = door_arc(c_t, +a, 0.22)  # the true door: vertical hinge at the +a edge
    centre, r, axis, _ = fit_circle_3d(tau)
    assert abs(axis[2]) > 0.99  # a vertical hinge
    assert np.max(np.linalg.norm(tau - gt, axis=1)) < 0.03
    assert np.all((tau - c_t) @ n >= -1e-9)  # it opens outward
    # a panel under the portrait ratio keeps the drop-down reading of its bar, off-centre or not
    wide = {"+a": 0.22, "-a": 0.08, "+b": 0.06, "-b": (PORTRAIT_SIDE_HINGE * 0.3 - 0.06) * 0.95}
    assert not hinge_across_bar(F, wide)
    tau_w, _, _, info_w = articulated_transfer(flap, c_s, F, c_t, F, wide, mode="arc")
    assert "hinge" not in info_w and abs(fit_circle_3d(tau_w)[2] @ a) > 0.99
    # the panel's shape may come from another walk than the extents (the part description's, which stops at
    # the seam between twin doors): it alone decides the reading, the extents still place the hinge
    over_seam = {"+a": 0.52, "-a": 0.08, "+b": 0.06, "-b": 0.44}  # the walk ran on into the twin door
    assert not hinge_across_bar(F, over_seam)
    tau_s, _, _, info_s = articulated_transfer(flap, c_s, F, c_t, F, over_seam, mode="arc", tgt_shape=tall)
    assert info_s["hinge"] == "across_bar" and info_s["panel_ratio"] == round(0.5 / 0.3, 3)
    assert info_s["bar_offset"] == round(0.14 / 0.3, 3)
    assert abs(fit_circle_3d(tau_s)[2][2]) > 0.99
    _, _, _, info_n = articulated_transfer(flap, c_s, F, c_t, F, tall, mode="arc", tgt_shape=wide)
    assert "hinge" not in info_n
    # a centred bar on the same portrait panel is a drop-down front's (a tilt-out front hinged at the floor):
    # a side-hinged door's bar sits toward its free edge
    centred = {"+a": 0.155, "-a": 0.145, "+b": 0.06, "-b": 0.44}
    assert bar_offset(centred) < SIDE_CLEAR_OFFSET and not hinge_across_bar(F, centred)
    tau_c, _, _, info_c = articulated_transfer(flap, c_s, F, c_t, F, centred, mode="arc")
    assert "hinge" not in info_c and abs(fit_circle_3d(tau_c)[2] @ a) > 0.99
    # ... until the panel is too tall for a drop-down door: then it is side-hinged, and the info says how far
    # off the middle the bar sits (which edge holds the hinge is then a guess)
    tall_centred = {"+a": 0.155, "-a": 0.145, "+b": 0.06, "-b": TALL_SIDE_HINGE * 0.3 - 0.06 + 0.01}
    assert hinge_across_bar(F, tall_centred)
    assert articulated_transfer(flap, c_s, F, c_t, F, tall_centred, mode="arc")[3]["side_offset"] == round(0.01 / 0.3, 3)
    assert info["side_offset"] == round(0.14 / 0.3, 3)  # the off-centre bar above: its edge is clear
    # a vertical bar never reads as hinged across it, whatever the panel
    Fv = np.stack([b, -a, n], 1)
    assert not hinge_across_bar(Fv, {"+a": 0.5, "-a": 0.5, "+b": 0.05, "-b": 0.05})
    # the side-hinged door as a source (hinge across its bar) onto the same tall panel: the same arc
    tau_b, _, _, _ = articulated_transfer(gt, c_t, F, c_t, F, tall, mode="arc")
    assert np.max(np.linalg.norm(tau_b - gt, axis=1)) < 0.01


def test_circle_fit():
    c = np.array([0.6, 0.0, 0.45])
    arc = door_arc(c, [0, -1.0, 0], 0.35)
    centre, r, axis, res = fit_circle_3d(arc)
    assert abs(r - np.hypot(0.35, 0.05)) < 1e-6 and res < 1e-8
    assert abs(abs(axis[2]) - 1) < 1e-9
    assert fit_circle_3d(c + np.linspace(0, 0.2, 8)[:, None] * np.array([1.0, 0, 0])) is None
