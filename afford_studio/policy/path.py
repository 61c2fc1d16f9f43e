"""TCP actions in path coordinates: where along the transferred trajectory, and how far off it, the gripper is.

In the aligned frame (``layout.aligned_rotation``) a trajectory tau starts at the origin, leaves along +x and
bends in the x-y plane (a door's arc, a flap's drop) or not at all (a drawer). A point on it is named by its
arc length ``s`` from the contact; the path's local frame there, ``F(s)``, is the aligned frame turned about z
by the heading ``phi(s)`` of tau's tangent. A TCP action [p (3), 6D rotation (6), width (1)] in the aligned
frame becomes [s, F(s)^T (p - tau(s)) (3), F(s)^T R (6D), width] (``PATH_ACTION_DIM`` = 11).

Holding a door of any radius then reads the same: s grows, the offset and the rotation relative to the path
stay what they were at the grasp. A policy trained on doors of 0.2-0.44 m hinge radius need not learn how
fast a 0.6 m door's handle turns: the path it is given says so.

Which ``s`` a training target gets: the projection of p onto tau once the gripper is commanded closed, 0 while
it is open (the approach: a pre-grasp pose in front of the handle lies on tau's first tangent, and projecting
it would read as an opened door). Widths between ``GATE_WIDTHS`` blend the two. Any ``s`` decodes exactly, so
decoding needs no gate: ``decode(encode(a)) == a``.

Beyond tau's ends the path goes on along its first and last segments, its heading held at the ends' values.
"""

from __future__ import annotations

import torch

PATH_ACTION_DIM = 1 + 3 + 6 + 1
"""A path action: [s (1), offset from tau(s) in F(s) (3), rotation in F(s), 6D (6), finger width (1)]."""
HOLD_WIDTHS = (0.008, 0.05)
"""Metres of measured finger width between which, with the fingers still (``HOLD_STILL``), the gripper is
holding something (fully closed: nothing between the fingers; above: open or opening)."""
DEFAULT_PROGRESS = 0.004
"""Metres per control step: the held-gripper floor (``advance_held``) a path-action checkpoint runs with
unless told otherwise (``eval --path-progress``), about half the demonstrations' pull speed."""
HOLD_STILL = 0.002
"""Metres: the measured width changed less than this between the last two observations."""
GATE_WIDTHS = (0.02, 0.06)
"""Metres of commanded finger width: at or below the first a target is projected onto tau (closed gripper),
at or above the second it gets s = 0 (open gripper), linear in between."""


class Path:
    """Arc length, points and headings of polylines ``tau`` (B, L, 3) in the aligned frame, for queries
    ``s`` (B, M): ``point(s)`` (B, M, 3), ``heading(s)`` (B, M), ``project(p)`` (B, M) for points (B, M, 3)."""

    def __init__(self, tau: torch.Tensor):
        if tau.ndim != 3 or tau.shape[1] < 2 or tau.shape[2] != 3:
            raise ValueError(f"a path needs a trajectory of shape (B, L >= 2, 3), got {tuple(tau.shape)}")
        self.tau = tau
        self.seg = tau[:, 1:] - tau[:, :-1]  # (B, L-1, 3)
        self.seg_len = self.seg.norm(dim=-1).clamp_min(1e-9)  # (B, L-1)
        self.S = torch.cat([torch.zeros_like(self.seg_len[:, :1]), self.seg_len.cumsum(-1)], dim=-1)  # (B, L)
        self.mid = 0.5 * (self.S[:, :-1] + self.S[:, 1:])  # (B, L-1) arc length of each segment's midpoint
        self.phi = _unwrapped_headings(self.seg)  # (B, L-1)

    def point(self, s: torch.Tensor) -> torch.Tensor:
        """tau at arc length s, linear along the segments (and along the end segments beyond the ends)."""
        L = self.S.shape[1]
        k = torch.searchsorted(self.S.contiguous(), s.contiguous()).clamp(1, L - 1)  # (B, M) segment k-1 .. k
        s0, s1 = self.S.gather(1, k - 1), self.S.gather(1, k)
        u = (s - s0) / (s1 - s0).clamp_min(1e-9)
        idx = (k - 1)[..., None].expand(*k.shape, 3)
        p0 = self.tau.gather(1, idx)
        d = self.seg.gather(1, idx)
        return p0 + u[..., None] * d

    def heading(self, s: torch.Tensor) -> torch.Tensor:
        """tau's tangent heading (radians about z) at arc length s: linear between the segments' midpoints,
        extrapolated from the end segments to tau's ends (a chord's heading is the tangent's at its middle),
        held beyond them."""
        n = self.mid.shape[1]
        if n == 1:
            return self.phi[:, :1].expand_as(s)
        s = torch.minimum(s.clamp_min(0.0), self.S[:, -1:])
        k = torch.searchsorted(self.mid.contiguous(), s.contiguous()).clamp(1, n - 1)
        m0, m1 = self.mid.gather(1, k - 1), self.mid.gather(1, k)
        u = (s - m0) / (m1 - m0).clamp_min(1e-9)
        f0, f1 = self.phi.gather(1, k - 1), self.phi.gather(1, k)
        return f0 + u * (f1 - f0)

    def project(self, p: torch.Tensor) -> torch.Tensor:
        """Arc length (B, M) of the nearest point of tau (the polyline itself, ends included) to points p."""
        rel = p[:, :, None, :] - self.tau[:, None, :-1, :]  # (B, M, L-1, 3)
        seg = self.seg[:, None]
        u = ((rel * seg).sum(-1) / self.seg_len[:, None].square()).clamp(0.0, 1.0)  # (B, M, L-1)
        d2 = (rel - u[..., None] * seg).square().sum(-1)
        k = d2.argmin(-1, keepdim=True)  # (B, M, 1)
        along = (u.gather(-1, k) * self.seg_len[:, None].expand_as(u).gather(-1, k))[..., 0]
        return self.S.gather(1, k[..., 0]) + along


def _unwrapped_headings(seg: torch.Tensor) -> torch.Tensor:
    """Headings (B, L-1) about z of segments (B, L-1, 3), continuous along the path; a segment too short to
    have a direction (under 0.1 mm in x-y) takes its predecessor's (the first: 0, the aligned frame's x)."""
    raw = torch.atan2(seg[..., 1], seg[..., 0])
    ok = seg[..., :2].norm(dim=-1) > 1e-4
    B, n = raw.shape
    raw0 = torch.cat([torch.zeros_like(raw[:, :1]), raw], dim=1)  # a virtual first segment along x
    ok0 = torch.cat([torch.ones_like(ok[:, :1]), ok], dim=1)
    pos = torch.arange(n + 1, device=raw.device).expand(B, n + 1)
    last_ok = torch.where(ok0, pos, torch.zeros_like(pos)).cummax(dim=1).values  # forward fill
    filled = raw0.gather(1, last_ok)
    step = filled[:, 1:] - filled[:, :-1]
    return torch.atan2(torch.sin(step), torch.cos(step)).cumsum(dim=1)


def _turn_z(v: torch.Tensor, phi: torch.Tensor) -> torch.Tensor:
    """Vectors (B, M, 3) turned about z by phi (B, M)."""
    c, s = torch.cos(phi), torch.sin(phi)
    x, y = v[..., 0], v[..., 1]
    return torch.stack([c * x - s * y, s * x + c * y, v[..., 2]], dim=-1)


def gate(width: torch.Tensor) -> torch.Tensor:
    """1 for a closed commanded width, 0 for an open one, linear between ``GATE_WIDTHS``."""
    lo, hi = GATE_WIDTHS
    return ((hi - width) / (hi - lo)).clamp(0.0, 1.0)


def encode(a: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
    """Aligned-frame TCP actions (B, T, 10) -> path actions (B, T, 11) along ``tau`` (B, L, 3)."""
    path = Path(tau.to(a.dtype))
    p, w = a[..., :3], a[..., 9]
    s = gate(w) * path.project(p)
    phi = path.heading(s)
    parts = [s[..., None], _turn_z(p - path.point(s), -phi), _turn_z(a[..., 3:6], -phi), _turn_z(a[..., 6:9], -phi),
             a[..., 9:10]]
    return torch.cat(parts, dim=-1)


def decode(a: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
    """Path actions (..., B, T, 11) -> aligned-frame TCP actions (..., B, T, 10) along ``tau`` (B, L, 3);
    differentiable in ``a`` (guidance takes gradients through it)."""
    lead, (B, T, D) = a.shape[:-3], a.shape[-3:]
    flat = a.reshape(-1, B, T, D).transpose(0, 1).reshape(B, -1, D)  # (B, M, 11)
    path = Path(tau.to(a.dtype))
    s = flat[..., 0]
    phi = path.heading(s)
    p = path.point(s) + _turn_z(flat[..., 1:4], phi)
    out = torch.cat([p, _turn_z(flat[..., 4:7], phi), _turn_z(flat[..., 7:10], phi), flat[..., 10:11]], dim=-1)
    return out.reshape(B, -1, T, D - 1).transpose(0, 1).reshape(*lead, B, T, D - 1)


def advance_held(a: torch.Tensor, tau: torch.Tensor, tcp: torch.Tensor, widths: torch.Tensor, start: int,
                 rate: float) -> torch.Tensor:
    """Path actions (B, T, 11) whose closed-gripper rows from ``start`` on are advanced along ``tau`` (B, L, 3)
    to at least s_now + (h - start + 1) x ``rate``, for the batch rows whose gripper holds something now:
    ``widths`` (B, 2) the measured finger widths at the last two observations (``HOLD_WIDTHS``,
    ``HOLD_STILL``), ``tcp`` (B, 3) the TCP now in the aligned frame (s_now: its projection on tau)."""
    lo, hi = HOLD_WIDTHS
    w_now = widths[:, -1]
    held = (w_now > lo) & (w_now < hi) & ((widths[:, -1] - widths[:, 0]).abs() < HOLD_STILL)  # (B,)
    if not bool(held.any()):
        return a
    s_now = Path(tau.to(a.dtype)).project(tcp.to(a.dtype)[:, None, :])[:, 0]  # (B,)
    T = a.shape[1]
    h = torch.arange(T, dtype=a.dtype, device=a.device) - start + 1  # (T,)
    floor = s_now[:, None] + rate * h[None, :]  # (B, T)
    rows = held[:, None] & (h[None, :] > 0) & (a[..., PATH_ACTION_DIM - 1] < GATE_WIDTHS[0])
    out = a.clone()
    out[..., 0] = torch.where(rows, torch.maximum(a[..., 0], floor), a[..., 0])
    return out
