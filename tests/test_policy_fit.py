"""The open-loop fit report: a perfect policy scores zero, a policy off by a known joint offset does not."""

from __future__ import annotations

import numpy as np
import torch

from afford_studio.policy.config import tiny_config
from afford_studio.policy.fit import open_loop_fit
from afford_studio.policy.policy import PredictResult
from afford_studio.policy.synthetic import write_synthetic_zarr


class _Replay:
    """Stands in for a policy: returns the dataset's own action window (plus an offset on joint 0)."""

    def __init__(self, cfg, ds, offset):
        self.cfg, self.ds, self.offset = cfg, ds, offset

    def predict(self, obs, affordance, seed=0):
        # find the window whose observation this is and return its actions
        st = obs["state"]
        for i in range(len(self.ds)):
            b = self.ds.batch(torch.tensor([i]))
            if torch.equal(b["obs"]["state"], st) and torch.equal(b["affordance"]["contact"], affordance["contact"]):
                a = b["action"].clone()
                a[..., 0] += self.offset
                return PredictResult(action=a[:, : self.cfg.n_action], action_full=a)
        raise AssertionError("window not found")


def test_open_loop_fit_zero_for_replay_and_grows_with_offset(tmp_path):
    from afford_studio.data.dataset import WindowDataset

    path = write_synthetic_zarr(tmp_path / "d.zarr", n_episodes=1, n_points=32, seed=3)
    cfg = tiny_config(n_points=32)
    ds = WindowDataset(path, cfg.horizon, cfg.n_obs, cfg.n_action, n_points=32)
    exact = open_loop_fit(_Replay(cfg, ds, 0.0), str(path), windows=6)
    assert exact.tcp_max_m < 1e-9 and exact.joint_mean_rad < 1e-9
    off = open_loop_fit(_Replay(cfg, ds, 0.1), str(path), windows=6)
    assert np.isclose(off.joint_mean_rad, 0.1 / 7, rtol=1e-4)  # one of 7 arm joints off by 0.1 rad
    assert 0.005 < off.tcp_mean_m < 0.1  # base yaw of 0.1 rad swings the TCP by centimetres
