"""How well a trained policy reproduces its demonstrations, open loop: sampled chunks vs demo actions.

For windows of a demo dataset, the policy samples a chunk from the window's observations (eta = 0 DDIM,
fixed seed) and the executed steps are compared with the demonstrated joint targets in TCP space (FK),
the space in which a grasp succeeds or misses. A cheap check of training before any closed-loop rollout.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch


@dataclass
class FitReport:
    windows: int
    tcp_mean_m: float  # mean over windows of the mean TCP error of the executed steps
    tcp_median_m: float
    tcp_max_m: float
    joint_mean_rad: float  # arm joints
    gripper_mean_m: float  # finger joints


def open_loop_fit(policy, data: str, windows: int = 40, seed: int = 0) -> FitReport:
    """Sample ``windows`` random windows of ``data`` (a collector zarr) and score the policy's chunks on them."""
    from afford_studio.data.dataset import WindowDataset
    from afford_studio.robot.panda import Panda

    cfg = policy.cfg
    ds = WindowDataset(data, cfg.horizon, cfg.n_obs, cfg.n_action, n_points=cfg.input_points)
    idx = np.random.default_rng(seed).choice(len(ds), min(windows, len(ds)), replace=False)
    panda = Panda()
    s, e = cfg.n_obs - 1, cfg.n_obs - 1 + cfg.n_action
    tcp, joint, grip = [], [], []
    for i in idx:
        b = ds.batch(torch.tensor([int(i)]))
        a = policy.predict(b["obs"], b["affordance"], seed=seed).action_full[0, s:e].double().numpy()  # (n_action, 9)
        g = b["action"][0, s:e].double().numpy()
        P, _ = panda.fk_pos_jac_batch(a)
        G, _ = panda.fk_pos_jac_batch(g)
        tcp.append(float(np.linalg.norm(P - G, axis=1).mean()))
        joint.append(float(np.abs(a[:, :7] - g[:, :7]).mean()))
        grip.append(float(np.abs(a[:, 7:] - g[:, 7:]).mean()))
    return FitReport(len(idx), float(np.mean(tcp)), float(np.median(tcp)), float(np.max(tcp)), float(np.mean(joint)),
                     float(np.mean(grip)))
