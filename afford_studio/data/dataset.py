"""The one windowed training dataset over the collector's zarr replay store (Diffusion Policy semantics).

Layout read (a zarr group of format 2 or 3 in Diffusion Policy's replay-buffer layout): ``data/point_cloud``
(T, N, 3) (or (T, N, 3 + C) as DP3 stores xyz + rgb: the first three channels are used), ``data/state``
(T, 16), ``data/action`` (T, 9), ``meta/episode_ends`` (E,) exclusive cumulative ends, and, only for the
variants that are conditioned on them (``affordance=True``), ``data/contact`` (T, 3) and
``data/trajectory`` (T, 8, 3). When the root attribute ``committed_episodes`` exists (the collector's
commit marker) only that many episodes are read; rows past them are ignored. A store without it (written
by another tool, e.g. DP3's generators) is read whole.

Windows follow Diffusion Policy's SequenceSampler: a window of ``horizon`` frames may start up to
``n_obs - 1`` frames before an episode's first frame and end up to ``n_action - 1`` frames after its last
(both capped at ``horizon - 1``); the missing frames repeat the episode's edge frame. Observations are the
window's first ``n_obs`` frames, actions all ``horizon`` frames. When the stored clouds have more than
``n_points`` points the first ``n_points`` are kept: a prefix of a farthest-point-sampled set is itself
farthest-point sampled. Episode subsets (a validation split, one task or object) come from
``split_episodes`` / ``select_episodes`` and the ``episodes`` argument.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

BASE_KEYS = ("data/point_cloud", "data/state", "data/action")
AFFORDANCE_KEYS = ("data/contact", "data/trajectory")
REQUIRED_KEYS = BASE_KEYS + AFFORDANCE_KEYS + ("meta/episode_ends",)  # what the affordance variants need


def window_indices(episode_ends: np.ndarray, horizon: int, pad_before: int, pad_after: int) -> np.ndarray:
    """Frame indices (W, horizon) of every window, edge-padded inside its episode."""
    pad_before = min(max(pad_before, 0), horizon - 1)
    pad_after = min(max(pad_after, 0), horizon - 1)
    rows = []
    start = 0
    for end in np.asarray(episode_ends, dtype=np.int64):
        length = int(end) - start
        if length <= 0:
            start = int(end)
            continue
        for s in range(-pad_before, length - horizon + pad_after + 1):
            rows.append(start + np.clip(np.arange(s, s + horizon), 0, length - 1))
        start = int(end)
    if not rows:
        raise ValueError(f"no windows of horizon {horizon} in episodes ending at {list(episode_ends)}")
    return np.stack(rows).astype(np.int64)


def split_episodes(n_episodes: int, val_ratio: float = 0.0, seed: int = 42) -> tuple[list[int], list[int]]:
    """Train / validation episode indices: a seeded random ``val_ratio`` share held out, at least one kept
    for training."""
    n_val = int(round(n_episodes * val_ratio))
    n_val = min(n_val, n_episodes - 1) if n_episodes > 1 else 0
    val = set(np.random.default_rng(seed).choice(n_episodes, n_val, replace=False).tolist()) if n_val else set()
    return [e for e in range(n_episodes) if e not in val], sorted(val)


def select_episodes(path: str | os.PathLike, where: Callable[[dict], bool]) -> list[int]:
    """Indices of the committed episodes whose info dict (``episode_infos``: task, object_id, split, level,
    ...) satisfies ``where``."""
    from afford_studio.data.replay import episode_infos

    return [i["episode"] for i in episode_infos(path) if where(i)]


class WindowDataset(Dataset):
    """Horizon windows of a replay buffer, all arrays held in memory as torch tensors.

    ``__getitem__`` returns ``dict(obs=dict(point_cloud (n_obs, N, 3), state (n_obs, 16)),
    affordance=dict(contact (3,), trajectory (L, 3)), action (horizon, 9))``; ``batch(idx)`` returns the
    same with a leading batch axis, gathered without Python loops (used by the trainer). ``episodes``
    keeps only those episodes (in that order). ``affordance=False`` (the ``dp3`` variant) neither needs
    nor loads ``contact`` / ``trajectory``; ``affordance`` is then an empty dict.
    """

    def __init__(
        self,
        path: str | Path,
        horizon: int,
        n_obs: int,
        n_action: int,
        n_points: int | None = None,
        episodes: list[int] | None = None,
        affordance: bool = True,
    ):
        from afford_studio.data.replay import checked_episode_ends, committed_count, open_replay

        from afford_studio.errors import DatasetError

        path = Path(path)
        if not path.exists():
            raise DatasetError(path, "dataset does not exist")
        try:
            root = open_replay(path)
        except DatasetError:
            raise
        except Exception as exc:  # zarr raises many types for a folder that is not a store
            raise DatasetError(path, f"not a zarr store ({exc.__class__.__name__}: {exc})") from None
        needed = BASE_KEYS + (AFFORDANCE_KEYS if affordance else ())
        missing = [k for k in needed if k not in root]
        if missing:
            why = "" if affordance else " (the dp3 variant needs no contact / trajectory)"
            raise DatasetError(path, f"lacks {missing} (needs {list(needed) + ['meta/episode_ends']}){why}")
        ends = checked_episode_ends(root, path, committed_count(root))  # 1-D integers, increasing from > 0
        if len(ends) == 0:
            raise DatasetError(path, "holds no (committed) episodes")
        total = int(ends[-1])
        from afford_studio.data.integrity import read_array

        arrays = {k.split("/")[1]: read_array(root[k], path, k, total).astype(np.float32) for k in needed}
        for k, a in arrays.items():
            if a.shape[0] != total:
                raise DatasetError(path, f"data/{k} has {a.shape[0]} frames but episode_ends ends at {total}")
            if not np.all(np.isfinite(a)):
                raise DatasetError(path, f"data/{k} holds NaN or inf")
        pc = arrays["point_cloud"]
        if pc.ndim != 3 or pc.shape[2] < 3:
            raise DatasetError(path, f"data/point_cloud has shape {pc.shape}, expected (T, N, 3) or (T, N, 3 + C)")
        if pc.shape[2] > 3:  # DP3's xyz + rgb clouds: the encoders take xyz
            arrays["point_cloud"] = np.ascontiguousarray(pc[..., :3])
        if n_points is not None:
            n_have = arrays["point_cloud"].shape[1]
            if n_have < n_points:
                raise DatasetError(path, f"clouds have {n_have} points, the policy needs {n_points}")
            arrays["point_cloud"] = np.ascontiguousarray(arrays["point_cloud"][:, :n_points])
        if episodes is not None:
            episodes = [int(e) for e in episodes]
            bad = [e for e in episodes if not 0 <= e < len(ends)]
            if bad or not episodes:
                raise DatasetError(path, f"episodes {bad or episodes} not among its {len(ends)} committed episodes")
            starts = np.concatenate([[0], ends[:-1]])
            keep = np.concatenate([np.arange(starts[e], ends[e]) for e in episodes])
            arrays = {k: a[keep] for k, a in arrays.items()}
            ends = np.cumsum([ends[e] - starts[e] for e in episodes]).astype(np.int64)

        self.path = path
        self.horizon, self.n_obs, self.n_action = horizon, n_obs, n_action
        self.episode_ends = ends
        self.arrays = {k: torch.from_numpy(a) for k, a in arrays.items()}
        try:
            index = window_indices(ends, horizon, n_obs - 1, n_action - 1)  # (W, horizon)
        except ValueError:
            lengths = np.diff(np.concatenate([[0], ends]))
            raise DatasetError(path, f"no training window: its episodes have {int(lengths.max())} frames at most, "
                                     f"a window of horizon {horizon} (n_obs {n_obs}, n_action {n_action}) needs an "
                                     f"episode of at least {horizon - n_obs - n_action + 2}") from None
        self.index = torch.from_numpy(index)

    @property
    def n_episodes(self) -> int:
        return len(self.episode_ends)

    def __len__(self) -> int:
        return self.index.shape[0]

    def batch(self, idx: torch.Tensor) -> dict:
        """Windows ``idx`` (B,) stacked: obs point_cloud (B, n_obs, N, 3), state (B, n_obs, 16),
        affordance contact (B, 3), trajectory (B, L, 3), action (B, horizon, 9)."""
        frames = self.index[idx]  # (B, horizon)
        obs_frames = frames[:, : self.n_obs]  # (B, n_obs)
        a = self.arrays
        aff = {k: a[k][frames[:, 0]] for k in ("contact", "trajectory") if k in a}
        return dict(
            obs=dict(point_cloud=a["point_cloud"][obs_frames], state=a["state"][obs_frames]),
            affordance=aff,
            action=a["action"][frames],
        )

    def __getitem__(self, i: int) -> dict:
        b = self.batch(torch.tensor([i]))
        return dict(
            obs={k: v[0] for k, v in b["obs"].items()},
            affordance={k: v[0] for k, v in b["affordance"].items()},
            action=b["action"][0],
        )
