"""Small synthetic replay buffers in the collector's zarr layout, for tests and smoke runs of the policy.

Each episode: a contact point c near (0.55, 0, 0.35); the Panda moves in joint space from a perturbed
ready pose to an IK solution at c (gripper open), closes the gripper, then pulls along -x through the
post-contact trajectory tau (8 points, tau[0] = c). The "scene" cloud is a plate behind the handle plus a
handle bar at c, so the cloud carries where c is. State = joints (9) + TCP position (3) + TCP quaternion
wxyz (4); action[t] = joints of frame t + 1.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from afford_studio.robot.panda import READY_Q, Panda
from afford_studio.robot.state import STATE_DIM, state_from_tcp


def synthetic_episode(panda: Panda, rng: np.random.Generator, n_points: int, approach: int = 12) -> dict:
    """One episode's arrays (see the module docstring)."""
    c = np.array([0.55, 0.0, 0.35]) + rng.uniform(-0.08, 0.08, 3)
    q0 = READY_Q.copy()
    q0[:7] += rng.normal(0, 0.05, 7)
    goal = panda.ik(c, q0=q0, position_only=True, restarts=5, rng=rng).q
    qs = [q0 + (goal - q0) * s for s in np.linspace(0, 1, approach)]
    closed = goal.copy()
    closed[7:] = 0.01
    qs += [closed, closed]
    tau = c[None] + np.linspace(0, 1, 8)[:, None] * np.array([-0.15, 0.0, 0.0])
    q = closed
    for p in tau[1:]:
        q = panda.ik(p, q0=q, position_only=True, restarts=2, rng=rng).q
        q[7:] = 0.01
        qs.append(q)
    Q = np.stack(qs).astype(np.float32)  # (T, 9)
    T = len(Q)
    state = np.zeros((T, STATE_DIM), np.float32)
    for t in range(T):
        state[t] = state_from_tcp(Q[t], panda.fk(Q[t]))
    action = np.concatenate([Q[1:], Q[-1:]])
    n_plate = n_points - n_points // 8
    plate = c + np.stack(
        [np.full(n_plate, 0.03), rng.uniform(-0.2, 0.2, n_plate), rng.uniform(-0.2, 0.2, n_plate)], -1
    )
    bar = c + np.stack([rng.uniform(-0.01, 0.01, n_points // 8), rng.uniform(-0.05, 0.05, n_points // 8),
                        rng.uniform(-0.01, 0.01, n_points // 8)], -1)
    cloud = np.concatenate([plate, bar]).astype(np.float32)
    cloud = cloud[rng.permutation(n_points)]
    clouds = np.repeat(cloud[None], T, 0) + rng.normal(0, 0.002, (T, n_points, 3)).astype(np.float32)
    return dict(
        point_cloud=clouds.astype(np.float32),
        state=state,
        action=action.astype(np.float32),
        contact=np.repeat(c[None], T, 0).astype(np.float32),
        trajectory=np.repeat(tau[None], T, 0).astype(np.float32),
    )


def write_synthetic_zarr(path: str | Path, n_episodes: int = 4, n_points: int = 128, seed: int = 0) -> Path:
    """Write ``n_episodes`` synthetic episodes as a zarr v3 group at ``path`` and return the path."""
    import zarr

    path = Path(path)
    rng = np.random.default_rng(seed)
    panda = Panda()
    eps = [synthetic_episode(panda, rng, n_points) for _ in range(n_episodes)]
    root = zarr.open_group(str(path), mode="w")
    for k in eps[0]:
        root.create_array(f"data/{k}", data=np.concatenate([e[k] for e in eps]))
    root.create_array("meta/episode_ends", data=np.cumsum([len(e["action"]) for e in eps]).astype(np.int64))
    return path
