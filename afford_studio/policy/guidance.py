"""Adaptive affordance guidance (docs/method.md, section 6): a gated contact loss and the DSG update.

At DDIM iteration k with noisy sample a_k and predicted noise eps:

1. a0_hat = clip((a_k - sqrt(1 - ab_k) eps) / sqrt(ab_k)); un-normalized to joints q (T, 9);
   p_ee = tcp_positions(q) (T, 3), differentiable (pinocchio Jacobian in the backward pass).
2. L_g = sum over horizon steps h in the considered range of ||p_ee[h] - c|| * [||p_ee[h] - c|| < theta]
   (optionally also only steps whose predicted gripper is open). Steps outside the gate contribute 0.
3. Gradient of L_g:
   * ``grad_through="x0"`` (default, release): w.r.t. a0_hat with eps held fixed. Since
     d a0_hat / d a_k = I / sqrt(ab_k), this is the gradient w.r.t. a_k up to a positive factor, which the
     normalization in step 4 removes. It is taken at the clipped a0_hat (the value that enters mu), so
     clipped coordinates still receive the gradient (straight-through clip).
   * ``grad_through="network"`` (DSG): w.r.t. a_k through a second, grad-enabled U-Net forward
     (straight-through clip again). The gate is decided on the no-grad a0_hat first, so iterations with
     nothing in the gate never run the extra forward.
4. DSG step with eta = 1: mu = sqrt(ab_prev) a0_hat + sqrt(1 - ab_prev - sigma^2) eps,
   r = sqrt(n) sigma, d* = -r grad / ||grad||, d_sample = sigma z, mix = d_sample + g (d* - d_sample),
   a_{k-1} = mu + r mix / ||mix||. ``n_mode="TD"`` (DSG): n = T x 9 and the norms of grad and mix are
   taken per batch item over the whole (T x 9) sample. ``n_mode="D"`` (the default): n = 9, the release's
   and the paper's "n = action dimensions", and the norms are taken per horizon row, so each gated row is
   pushed by r = 3 sigma. That per-row normalization is this project's choice, not the release's: the
   release takes r = sqrt(D) sigma but normalizes the gradient (and the mix) over the whole gradient tensor
   at once, so all gated rows share that one radius. Neither mode reproduces the release bit for bit.
   Where the gradient is exactly zero (nothing in the gate for that item, or that row in "D" mode) the
   update is the plain eta = 1 DDIM step mu + sigma z with the same z, bit for bit. The last DDIM step has
   sigma = 0, so guidance cannot act there (r = 0) and the result is a0_hat, as in DSG.

Post-contact trajectory guidance (``GuidanceConfig.trajectory``, an extension, off by default): L_g also
sums, over the steps in the horizon range whose predicted gripper is closed (width < ``open_width``) and
whose TCP lies within ``traj_theta`` of the transferred trajectory tau (the polyline through its waypoints,
world frame), the distance ||p_ee[h] - proj_tau(p_ee[h])|| to the nearest point of that polyline. The
projection is held constant for the gradient, so d/dp = (p - proj) / ||p - proj||, and the rest (closed-form
x0 gradient, DSG update, per-row normalization, bit-exact fallback) is the contact term's. With the option
off nothing is computed for it and every result is the contact guidance's.

Post-contact turn guidance (``GuidanceConfig.turn``, an extension, off by default; TCP-action policies):
on the trajectory term's gated steps h, with the chunk's first step gated too, L_g also gains
turn_weight x |wrap((psi_h - psi_0) - (phi_h - phi_0))|: psi the heading about the vertical of the predicted
approach axis, phi that of tau's tangent where the step projects on tau (held constant). A held door turns
its handle by the turn of the handle's path, so the gripper should too; the gradient reaches the 6D rotation
columns only, by autograd through the normalizer and the frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from afford_studio.policy.config import GuidanceConfig
from afford_studio.policy.normalizer import LinearNormalizer
from afford_studio.policy.layout import Layout

JOINT_LAYOUT = Layout()
"""The paper's layout (joint targets, world frame): the default of every function here."""


@dataclass
class GateResult:
    """Gated contact loss of a batch of action sequences."""

    loss: torch.Tensor  # (B,) L_g per batch item
    dist: torch.Tensor  # (B, T) ||p_ee - c|| per horizon step
    active: torch.Tensor  # (B, T) bool, steps inside the gate
    tcp: torch.Tensor  # (B, T, 3) TCP positions
    traj_active: torch.Tensor | None = None  # (B, T) bool, steps in the trajectory term's gate (all False when
    #                                          ``GuidanceConfig.trajectory`` is off)


def project_to_polyline(p: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """The nearest point (B, T, 3) of each polyline ``poly`` (B, L, 3) (its segments between consecutive
    waypoints, ends included) to the points ``p`` (B, T, 3); ties go to the earliest segment."""
    return _projection(p, poly)[0]


def _projection(p: np.ndarray, poly: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``project_to_polyline``'s points (B, T, 3) and their arc length along the polyline (B, T)."""
    if poly.shape[1] == 1:
        return np.broadcast_to(poly, p.shape).copy(), np.zeros(p.shape[:2])
    a = poly[:, None, :-1]  # (B, 1, L-1, 3)
    ab = poly[:, None, 1:] - a
    den = (ab * ab).sum(-1)  # (B, 1, L-1)
    t = np.clip(((p[:, :, None] - a) * ab).sum(-1) / np.where(den > 0, den, 1.0), 0.0, 1.0)  # repeated: t = 0
    q = a + t[..., None] * ab  # (B, T, L-1, 3)
    k = ((p[:, :, None] - q) ** 2).sum(-1).argmin(-1)  # (B, T)
    seg = np.sqrt(den[:, 0])  # (B, L-1) segment lengths
    start = np.concatenate([np.zeros((len(seg), 1)), np.cumsum(seg, -1)[:, :-1]], -1)  # (B, L-1)
    s = np.take_along_axis(start, k, 1) + np.take_along_axis(t, k[..., None], 2)[..., 0] * np.take_along_axis(seg, k, 1)
    return np.take_along_axis(q, k[..., None, None], axis=2)[:, :, 0], s


def tangent_heading(p: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """The heading (B, T), radians about the world's vertical, of the polyline's tangent where each point of
    ``p`` (B, T, 3) projects on ``poly`` (B, L, 3): the segments' headings (unwrapped along the polyline),
    interpolated linearly in arc length between the segments' midpoints and extrapolated to the ends, so it
    turns smoothly along a door's arc (at a waypoint of an arc: its tangent) rather than in one step per
    segment. Segments shorter than 1 mm take their neighbour's."""
    _, s = _projection(p, poly)
    d = np.diff(poly, axis=1)  # (B, L-1, 3)
    seg = np.linalg.norm(d, axis=-1)  # (B, L-1)
    out = np.zeros(s.shape)
    for b in range(len(poly)):
        keep = seg[b] > 1e-3
        if not keep.any():
            continue
        h = np.unwrap(np.arctan2(d[b, keep, 1], d[b, keep, 0]))
        mid = (np.cumsum(seg[b]) - 0.5 * seg[b])[keep]
        if len(h) > 1:  # extend linearly to both ends of the polyline
            total = float(seg[b].sum())
            lo = h[0] - (h[1] - h[0]) * mid[0] / (mid[1] - mid[0])
            hi = h[-1] + (h[-1] - h[-2]) * (total - mid[-1]) / (mid[-1] - mid[-2])
            mid, h = np.concatenate([[0.0], mid, [total]]), np.concatenate([[lo], h, [hi]])
        out[b] = np.interp(s[b], mid, h)
    return out


def approach_heading(a_world: torch.Tensor) -> torch.Tensor:
    """The heading (...,), radians about the world's vertical, of the approach axis (the rotation's third
    column, the hand's z) of TCP actions (..., 10) in the world frame; differentiable in the 6D columns."""
    x, y = a_world[..., 3:6], a_world[..., 6:9]
    x = x / x.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    y = y - (x * y).sum(-1, keepdim=True) * x
    z = torch.cross(x, y, dim=-1)
    return torch.atan2(z[..., 1], z[..., 0])


def turn_errors(world: torch.Tensor, traj: torch.Tensor, cfg: GuidanceConfig,
                reference: torch.Tensor | None = None) -> tuple[np.ndarray, np.ndarray]:
    """For world-frame TCP actions ``world`` (B, T, 10): each row's turn error (B, T), radians about the vertical,
    wrap((psi_h - psi_r) - (phi_h - phi_r)), and the gate (B, T) it is read on: a closed gripper within
    ``traj_theta`` of tau, for the row and for the reference r. The reference is ``reference`` (B, 10), the
    gripper's actual pose now (world TCP action), or else the chunk's row 0 (which the gate then leaves out)."""
    pos = world[..., :3].detach().cpu().double().numpy()
    poly = traj.detach().cpu().double().numpy()
    held = lambda p, w: (np.linalg.norm(p - project_to_polyline(p, poly), axis=-1) < cfg.traj_theta) & (  # noqa: E731
        w < cfg.open_width)
    gate = held(pos, world[..., 9].detach().cpu().double().numpy())
    phi = tangent_heading(pos, poly)
    psi = approach_heading(world.detach().double()).cpu().numpy()
    if reference is None:
        ref_ok, phi_r, psi_r = gate[:, :1].copy(), phi[:, :1], psi[:, :1]
        gate[:, 0] = False
    else:
        r = reference.detach().cpu().double().numpy()[:, None]  # (B, 1, 10)
        ref_ok = held(r[..., :3], r[..., 9])
        phi_r, psi_r = tangent_heading(r[..., :3], poly), approach_heading(reference.detach().double()).cpu().numpy()[:, None]
    gate &= ref_ok
    err = (psi - psi_r) - (phi - phi_r)
    return np.arctan2(np.sin(err), np.cos(err)), gate


def project_turn(world: torch.Tensor, traj: torch.Tensor, cfg: GuidanceConfig,
                 reference: torch.Tensor | None = None) -> tuple[torch.Tensor, np.ndarray]:
    """World-frame TCP actions (B, T, 10) with each gated row's rotation turned about the world's vertical by
    minus its turn error (``turn_errors``, against ``reference``), so the held gripper turns as tau's tangent
    turns; positions and widths untouched. Returns the actions and the gate."""
    err, gate = turn_errors(world, traj, cfg, reference)
    a = -np.where(gate, err, 0.0)  # (B, T)
    c, s_ = torch.from_numpy(np.cos(a)).to(world), torch.from_numpy(np.sin(a)).to(world)
    out = world.clone()
    for k in (3, 6):  # both 6D columns: v -> Rz(a) v
        x, y = world[..., k], world[..., k + 1]
        out[..., k], out[..., k + 1] = c * x - s_ * y, s_ * x + c * y
    return out, gate


def turn_term(q: torch.Tensor, contact: torch.Tensor, rot: torch.Tensor | None, traj: torch.Tensor,
              traj_gate: np.ndarray, cfg: GuidanceConfig, layout: "Layout") -> tuple[torch.Tensor, np.ndarray]:
    """The turn guidance's loss (B,) and gate (B, T) for policy-frame TCP actions ``q`` (B, T, 10), which may
    require grad: on the steps of ``traj_gate`` (the trajectory gate) whose chunk's first step is in it too,
    ``cfg.turn_weight`` x |wrap((psi_h - psi_0) - (phi_h - phi_0))|, psi the predicted approach heading,
    phi tau's tangent heading at the projection (held constant, as the trajectory term's projections)."""
    world = layout.actions_out(q, contact, rot, traj)  # (B, T, 10)
    pos = world[..., :3].detach().cpu().double().numpy()
    phi = tangent_heading(pos, traj.detach().cpu().double().numpy())  # (B, T)
    gate = traj_gate & traj_gate[:, :1]
    gate[:, 0] = False
    psi = approach_heading(world)  # (B, T)
    want = torch.from_numpy(phi - phi[:, :1]).to(psi)
    turned = psi - psi[:, :1].detach()
    err = torch.atan2(torch.sin(turned - want), torch.cos(turned - want))
    g = torch.from_numpy(gate).to(psi.device)
    loss = cfg.turn_weight * torch.where(g, err.abs(), torch.zeros_like(err)).sum(-1)
    return loss, gate


def _traj_gate(tdist, width, in_range, cfg: GuidanceConfig):
    """Steps in the trajectory term's gate: near tau, gripper closed, inside the horizon range."""
    return (tdist < cfg.traj_theta) & (width < cfg.open_width) & in_range


def _need_traj(cfg: GuidanceConfig, traj) -> bool:
    if not (cfg.trajectory or cfg.turn):
        return False
    if traj is None:
        raise ValueError("trajectory guidance needs affordance['trajectory'] (B, L, 3)")
    return True


def gated_contact_loss(
    a0: torch.Tensor,  # (B, T, 9) normalized actions
    normalizer: LinearNormalizer,
    contact: torch.Tensor,  # (B, 3) world frame
    cfg: GuidanceConfig,
    base_pose: np.ndarray | torch.Tensor | None = None,
    layout: Layout = JOINT_LAYOUT,
    rot: torch.Tensor | None = None,  # (B, 3, 3) the aligned frame's rotation (``Layout.rotation``)
    traj: torch.Tensor | None = None,  # (B, L, 3) world frame; read by ``cfg.trajectory`` and by path actions
) -> GateResult:
    """L_g of docs/method.md, section 6 (differentiable w.r.t. ``a0`` where a0 requires grad). ``a0`` is in the
    policy's action space and frame (``layout``): joint targets (paper) or TCP actions. With
    ``cfg.trajectory`` it includes the trajectory term (its projections on tau detached)."""
    q = normalizer.unnormalize("action", a0)  # (B, T, D) policy-frame actions
    tcp = layout.tcp(q, contact, base_pose, rot, traj)  # (B, T, 3)
    diff = tcp - contact[:, None, :]
    dist = diff.square().sum(-1).clamp_min(1e-18).sqrt()  # (B, T), safe gradient at 0
    T = a0.shape[1]
    stop = T if cfg.horizon_stop is None else cfg.horizon_stop
    in_range = torch.zeros(T, dtype=torch.bool, device=a0.device)
    in_range[cfg.horizon_start : stop] = True
    active = (dist.detach() < cfg.theta) & in_range
    if cfg.open_gripper_only:
        active &= layout.width(q).detach() > cfg.open_width
    loss = torch.where(active, dist, torch.zeros_like(dist)).sum(-1)  # (B,)
    traj_active = torch.zeros_like(active)
    if _need_traj(cfg, traj):
        poly = traj.detach().cpu().double().numpy()
        proj = torch.from_numpy(project_to_polyline(tcp.detach().cpu().double().numpy(), poly)).to(tcp)
        tdist = (tcp - proj).square().sum(-1).clamp_min(1e-18).sqrt()  # (B, T)
        traj_gate = _traj_gate(tdist.detach(), layout.width(q).detach(), in_range, cfg)
        traj_active = traj_gate if cfg.trajectory else torch.zeros_like(traj_gate)
        if cfg.trajectory:
            loss = loss + torch.where(traj_gate, tdist, torch.zeros_like(tdist)).sum(-1)
        if cfg.turn:
            tl, tg = turn_term(q, contact, rot, traj, traj_gate.cpu().numpy(), cfg, layout)
            loss = loss + tl
            traj_active = traj_active | torch.from_numpy(tg).to(traj_active.device)
    return GateResult(loss=loss, dist=dist.detach(), active=active, tcp=tcp.detach(), traj_active=traj_active)


def dsg_update(
    mu: torch.Tensor,  # (B, T, D) DDIM mean
    d_sample: torch.Tensor,  # (B, T, D) sigma_k z, the stochastic DDIM offset
    sigma: float,
    grad: torch.Tensor,  # (B, T, D) gradient of L_g (zeros where no guidance)
    rate: float,
    n_mode: str,
) -> torch.Tensor:  # (B, T, D) a_{k-1}
    """The DSG update; exactly ``mu + d_sample`` wherever ``grad`` is zero (per item or per row)."""
    plain = mu + d_sample
    dims = (1, 2) if n_mode == "TD" else (2,)
    n = mu.shape[1] * mu.shape[2] if n_mode == "TD" else mu.shape[2]
    r = math.sqrt(n) * sigma
    gnorm = grad.norm(dim=dims, keepdim=True)
    has = gnorm > 0
    d_star = -r * grad / gnorm.clamp_min(1e-30)
    mix = d_sample + rate * (d_star - d_sample)
    guided = mu + r * mix / mix.norm(dim=dims, keepdim=True).clamp_min(1e-30)
    return torch.where(has, guided, plain)


def x0_gradient(
    a0: torch.Tensor,  # (B, T, 9) normalized, clipped a0_hat (no grad)
    normalizer: LinearNormalizer,
    contact: torch.Tensor,  # (B, 3)
    cfg: GuidanceConfig,
    base_pose=None,
    need_grad: bool = True,
    layout: Layout = JOINT_LAYOUT,
    rot: torch.Tensor | None = None,  # (B, 3, 3) the aligned frame's rotation
    traj: torch.Tensor | None = None,  # (B, L, 3) world frame; read by ``cfg.trajectory`` and by path actions
) -> tuple[torch.Tensor | None, GateResult]:
    """Gate at a0_hat and, if anything is active and ``need_grad``, d L_g / d a0_hat (B, T, 9).

    Closed form of what autograd gives through ``tcp_positions`` (checked in the tests): with
    q = (a0 - offset) / scale and the TCP position Jacobian J(q) (3 x 9),
    dL/da0[h] = J(q[h])^T (p[h] - c) / ||p[h] - c|| / scale for gated steps h, 0 elsewhere.
    One pinocchio pass gives p and J together; no autograd graph is built (about 4x cheaper). A TCP-space
    policy (``layout``) predicts p itself (relative to c in the contact frame): J selects the position
    (turned by the frame's rotation in the aligned frame). The trajectory term (``cfg.trajectory``) adds
    J^T (p - proj) / ||p - proj|| / scale on its gated steps, the projection on tau held constant.
    """
    B, T, D = a0.shape
    mod = getattr(normalizer, "action")
    # numpy on these tiny arrays is several times cheaper than torch's per-op overhead
    q = normalizer.unnormalize("action", a0.detach()).reshape(-1, D).cpu().double().numpy()  # (BT, 9)
    base = None if base_pose is None else np.asarray(torch.as_tensor(base_pose, dtype=torch.float64))
    c = contact.detach().cpu().double().numpy()  # (B, 3)
    R = None if rot is None else np.repeat(rot.detach().cpu().double().numpy(), T, axis=0)  # (BT, 3, 3)
    Tr = None if traj is None else np.repeat(traj.detach().cpu().double().numpy(), T, axis=0)  # (BT, L, 3)
    P, J = layout.tcp_jacobian(q, np.repeat(c, T, axis=0), base, R, Tr)  # (BT, 3), (BT, 3, D)
    diff = P.reshape(B, T, 3) - c[:, None, :]
    dist = np.sqrt((diff * diff).sum(-1))  # (B, T)
    in_range = np.zeros(T, dtype=bool)
    in_range[cfg.horizon_start : T if cfg.horizon_stop is None else cfg.horizon_stop] = True
    active = (dist < cfg.theta) & in_range
    if cfg.open_gripper_only:
        active &= layout.width(q).reshape(B, T) > cfg.open_width
    loss = np.where(active, dist, 0.0).sum(-1)
    g_p = np.where(active[..., None], diff / np.maximum(dist, 1e-12)[..., None], 0.0)  # (B, T, 3) dL/dp
    traj_active = np.zeros_like(active)
    if _need_traj(cfg, traj):
        pos = P.reshape(B, T, 3)
        tdiff = pos - project_to_polyline(pos, traj.detach().cpu().double().numpy())
        tdist = np.sqrt((tdiff * tdiff).sum(-1))  # (B, T)
        traj_gate = _traj_gate(tdist, layout.width(q).reshape(B, T), in_range, cfg)
        if cfg.trajectory:
            traj_active = traj_gate.copy()
            loss = loss + np.where(traj_gate, tdist, 0.0).sum(-1)
            g_p = g_p + np.where(traj_gate[..., None], tdiff / np.maximum(tdist, 1e-12)[..., None], 0.0)
    g_turn = None
    if cfg.turn and traj_active is not None and _need_traj(cfg, traj):
        with torch.enable_grad():
            leaf = a0.detach().double().requires_grad_(True)
            qa = normalizer.unnormalize("action", leaf.to(a0.dtype)).double()
            R_t = None if rot is None else rot.detach().double()
            tl, tg = turn_term(qa, contact.detach().double(), R_t, traj, traj_gate, cfg, layout)
            if tg.any():
                (g_turn,) = torch.autograd.grad(tl.sum(), leaf)
        loss = loss + tl.detach().cpu().double().numpy()
        traj_active = traj_active | tg
    dev, dt = a0.device, a0.dtype
    gate = GateResult(
        loss=torch.from_numpy(loss).to(dev, dt),
        dist=torch.from_numpy(dist).to(dev, dt),
        active=torch.from_numpy(active).to(dev),
        tcp=torch.from_numpy(P.reshape(B, T, 3)).to(dev, dt),
        traj_active=torch.from_numpy(traj_active).to(dev),
    )
    if not need_grad or not (active.any() or traj_active.any()):
        return None, gate
    g_p = g_p.reshape(-1, 3)
    g_q = np.einsum("ni,nij->nj", g_p, J).reshape(B, T, D)
    grad = torch.from_numpy(g_q).to(dev, dt) / mod.scale  # d q / d a0 = 1 / scale
    if g_turn is not None:
        grad = grad + g_turn.to(dev, dt)  # already w.r.t. a0 (autograd through the normalizer)
    return grad, gate


def x0_gradient_autograd(
    a0: torch.Tensor, normalizer: LinearNormalizer, contact: torch.Tensor, cfg: GuidanceConfig, base_pose=None,
    layout: Layout = JOINT_LAYOUT, rot: torch.Tensor | None = None, traj: torch.Tensor | None = None,
) -> tuple[torch.Tensor | None, GateResult]:
    """Reference for :func:`x0_gradient`: the same gradient through ``layout.tcp`` with autograd."""
    with torch.enable_grad():
        leaf = a0.detach().requires_grad_(True)
        gate = gated_contact_loss(leaf, normalizer, contact, cfg, base_pose, layout=layout, rot=rot, traj=traj)
        if not bool((gate.active | gate.traj_active).any()):
            return None, gate
        (grad,) = torch.autograd.grad(gate.loss.sum(), leaf)
    return grad, gate


def network_gradient(
    sample: torch.Tensor,  # (B, T, D) a_k
    denoise,  # callable a_k -> a0_hat (B, T, D), differentiable (clip straight-through)
    normalizer: LinearNormalizer,
    contact: torch.Tensor,
    cfg: GuidanceConfig,
    base_pose=None,
    layout: Layout = JOINT_LAYOUT,
    rot: torch.Tensor | None = None,
    traj: torch.Tensor | None = None,
) -> torch.Tensor:
    """d L_g / d a_k through the denoising network (``denoise`` maps the noisy sample to a0_hat)."""
    with torch.enable_grad():
        leaf = sample.detach().requires_grad_(True)
        a0 = denoise(leaf)
        gate = gated_contact_loss(a0, normalizer, contact, cfg, base_pose, layout=layout, rot=rot, traj=traj)
        if not bool((gate.active | gate.traj_active).any()):
            return torch.zeros_like(sample)
        (grad,) = torch.autograd.grad(gate.loss.sum(), leaf)
    return grad
