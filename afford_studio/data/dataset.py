"""Window sampling over the replay store, with Diffusion Policy's ``SequenceSampler`` semantics.

A window is ``horizon`` consecutive steps of one episode; windows may start up to ``pad_before``
(default ``n_obs_steps - 1``) steps before the episode and end up to ``pad_after`` (default
``n_action_steps - 1``) steps after it; the missing steps repeat the episode's first / last step.
"""

from __future__ import annotations

import os

import numpy as np

from afford_studio.data.replay import STEP_KEYS, load_arrays


def create_indices(episode_ends: np.ndarray, sequence_length: int, pad_before: int = 0, pad_after: int = 0,
                   episode_mask: np.ndarray | None = None) -> np.ndarray:
    """(M, 4) rows ``buffer_start, buffer_end, sample_start, sample_end`` (Diffusion Policy's layout)."""
    episode_ends = np.asarray(episode_ends, dtype=np.int64)
    if episode_mask is None:
        episode_mask = np.ones(len(episode_ends), dtype=bool)
    pad_before = min(max(pad_before, 0), sequence_length - 1)
    pad_after = min(max(pad_after, 0), sequence_length - 1)
    rows = []
    for i, end in enumerate(episode_ends):
        if not episode_mask[i]:
            continue
        start = int(episode_ends[i - 1]) if i > 0 else 0
        length = int(end) - start
        for idx in range(-pad_before, length - sequence_length + pad_after + 1):
            b0 = max(idx, 0) + start
            b1 = min(idx + sequence_length, length) + start
            s0 = b0 - (idx + start)
            s1 = sequence_length - ((idx + sequence_length + start) - b1)
            rows.append((b0, b1, s0, s1))
    return np.asarray(rows, dtype=np.int64).reshape(-1, 4)


def sample_sequence(arr: np.ndarray, row: np.ndarray, sequence_length: int) -> np.ndarray:
    b0, b1, s0, s1 = (int(v) for v in row)
    sample = arr[b0:b1]
    if s0 == 0 and s1 == sequence_length:
        return np.asarray(sample)
    out = np.empty((sequence_length,) + arr.shape[1:], dtype=arr.dtype)
    out[s0:s1] = sample
    if s0 > 0:
        out[:s0] = sample[0]
    if s1 < sequence_length:
        out[s1:] = sample[-1]
    return out


def split_episodes(n_episodes: int, val_ratio: float = 0.0, seed: int = 42) -> tuple[np.ndarray, np.ndarray]:
    """Boolean train / validation masks over episodes (at least one train episode)."""
    val = np.zeros(n_episodes, dtype=bool)
    n_val = int(round(n_episodes * val_ratio))
    n_val = min(n_val, n_episodes - 1) if n_episodes > 1 else 0
    if n_val > 0:
        val[np.random.default_rng(seed).choice(n_episodes, n_val, replace=False)] = True
    return ~val, val


class SequenceSampler:
    """Windows of ``sequence_length`` over in-memory step arrays."""

    def __init__(self, arrays: dict[str, np.ndarray], episode_ends: np.ndarray, sequence_length: int,
                 pad_before: int = 0, pad_after: int = 0, episode_mask: np.ndarray | None = None):
        self.arrays = arrays
        self.sequence_length = int(sequence_length)
        self.indices = create_indices(episode_ends, sequence_length, pad_before, pad_after, episode_mask)

    def __len__(self) -> int:
        return len(self.indices)

    def sample_sequence(self, i: int) -> dict[str, np.ndarray]:
        row = self.indices[i]
        return {k: sample_sequence(v, row, self.sequence_length) for k, v in self.arrays.items()}


class AffordDataset:
    """Training windows from a replay store (a ``torch.utils.data.Dataset`` by duck typing).

    Item: ``{"obs": {"point_cloud": (n_obs, N, 3), "state": (n_obs, 16)}, "action": (horizon, 9),
    "contact": (3,), "trajectory": (8, 3)}`` as float32 numpy arrays (``as_torch=True`` gives tensors).
    ``episode_filter(info) -> bool`` keeps a subset of episodes (e.g. one task or split)."""

    def __init__(self, zarr_path: str | os.PathLike, horizon: int = 16, n_obs_steps: int = 2, n_action_steps: int = 8,
                 pad_before: int | None = None, pad_after: int | None = None, val_ratio: float = 0.0, seed: int = 42,
                 validation: bool = False, episode_filter=None, as_torch: bool = False, n_points: int | None = None):
        from afford_studio.data.replay import episode_infos

        self._kwargs = dict(zarr_path=zarr_path, horizon=horizon, n_obs_steps=n_obs_steps, n_action_steps=n_action_steps,
                            pad_before=pad_before, pad_after=pad_after, val_ratio=val_ratio, seed=seed,
                            episode_filter=episode_filter, as_torch=as_torch, n_points=n_points)
        self.zarr_path = str(zarr_path)
        self.horizon, self.n_obs_steps, self.n_action_steps = int(horizon), int(n_obs_steps), int(n_action_steps)
        self.pad_before = self.n_obs_steps - 1 if pad_before is None else int(pad_before)
        self.pad_after = self.n_action_steps - 1 if pad_after is None else int(pad_after)
        self.arrays, self.episode_ends = load_arrays(zarr_path, STEP_KEYS)
        if n_points is not None and n_points < self.arrays["point_cloud"].shape[1]:
            self.arrays["point_cloud"] = self.arrays["point_cloud"][:, :n_points]  # FPS order: a prefix is an FPS subset
        self.infos = episode_infos(zarr_path)
        train, val = split_episodes(len(self.episode_ends), val_ratio, seed)
        mask = val if validation else train
        if episode_filter is not None:
            mask = mask & np.array([bool(episode_filter(i)) for i in self.infos], dtype=bool)
        self.episode_mask = mask
        self.sampler = SequenceSampler(self.arrays, self.episode_ends, self.horizon, self.pad_before, self.pad_after, mask)
        self.as_torch = as_torch

    def get_validation_dataset(self) -> "AffordDataset":
        """The held-out episodes of the same ``val_ratio`` / ``seed`` split (Diffusion Policy's API)."""
        return AffordDataset(**{**self._kwargs, "validation": True})

    def stats(self) -> dict[str, dict[str, np.ndarray]]:
        """min / max / mean / std of action and state over the selected episodes (for normalizers)."""
        sel = np.zeros(len(self.arrays["action"]), dtype=bool)
        for i, end in enumerate(self.episode_ends):
            if self.episode_mask[i]:
                sel[(self.episode_ends[i - 1] if i else 0) : end] = True
        out = {}
        for k in ("action", "state", "contact"):
            v = self.arrays[k][sel]
            out[k] = {"min": v.min(0), "max": v.max(0), "mean": v.mean(0), "std": v.std(0)}
        pc = self.arrays["point_cloud"][sel].reshape(-1, 3)
        out["point_cloud"] = {"min": pc.min(0), "max": pc.max(0), "mean": pc.mean(0), "std": pc.std(0)}
        return out

    def __len__(self) -> int:
        return len(self.sampler)

    def __getitem__(self, i: int) -> dict:
        s = self.sampler.sample_sequence(i)
        To = self.n_obs_steps
        item = {
            "obs": {"point_cloud": s["point_cloud"][:To].astype(np.float32), "state": s["state"][:To].astype(np.float32)},
            "action": s["action"].astype(np.float32),
            "contact": s["contact"][0].astype(np.float32),
            "trajectory": s["trajectory"][0].astype(np.float32),
        }
        if self.as_torch:
            import torch

            item = {k: ({kk: torch.from_numpy(vv) for kk, vv in v.items()} if isinstance(v, dict) else torch.from_numpy(v))
                    for k, v in item.items()}
        return item
