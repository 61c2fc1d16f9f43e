"""What a replay store holds, checked before anything reads it: the one validation every store reader
shares (``dataset view``, ``dataset export --print-config``, ``dataset import`` from zarr).

A store is accepted when it is a zarr group (format 2 or 3) with ``meta/episode_ends`` (1-D, integer,
strictly increasing from > 0) and ``data/state`` and ``data/action`` (2-D, at least ``episode_ends[-1]``
rows), optionally ``data/point_cloud`` ((T, N, 3 + C): xyz, then e.g. DP3's rgb). Stores of other tools
(Diffusion Policy's, DP3's: state 9 / action 4 / xyz+rgb clouds, no attributes of ours) are accepted with
whatever widths they have; a store that says it is ours (root attribute ``format``) must have our widths
(state 16, action 9), since every reader then relies on them (robot joints, forward kinematics).

Every refusal is a :class:`afford_studio.errors.DatasetError` naming the store (or the array) and the
problem, so the CLI prints one line and exits 2.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from afford_studio.errors import DatasetError

#: the widths an afford-studio store has (data/replay.py's layout)
OUR_STATE, OUR_ACTION = 16, 9


@dataclass
class StoreLayout:
    """A checked store: its group, committed episode ends, and the shape / dtype of each ``data/`` array."""

    path: Path
    root: Any
    ends: np.ndarray  # (E,) int64, committed episodes only
    shapes: dict[str, tuple[int, ...]]  # data/<key> -> full shape (rows included)
    dtypes: dict[str, str]
    attrs: dict[str, Any] = field(default_factory=dict)

    @property
    def n_episodes(self) -> int:
        return len(self.ends)

    @property
    def n_frames(self) -> int:
        return int(self.ends[-1])

    @property
    def ours(self) -> bool:
        """Whether the arrays have our widths (the Panda's 9 joints in state and action): robot model,
        forward kinematics and the gripper plot apply."""
        return self.shapes["state"][1:] == (OUR_STATE,) and self.shapes["action"][1:] == (OUR_ACTION,)

    @property
    def point_channels(self) -> int | None:
        s = self.shapes.get("point_cloud")
        return None if s is None else int(s[2])

    def starts(self) -> np.ndarray:
        return np.concatenate([[0], self.ends[:-1]]).astype(np.int64)

    def read(self, key: str, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Rows ``start:stop`` of ``data/<key>``; a damaged chunk is a DatasetError naming the array."""
        stop = self.n_frames if stop is None else stop
        try:
            return np.asarray(self.root[f"data/{key}"][start:stop])
        except Exception as exc:  # numcodecs / zarr raise many types for a damaged chunk
            raise DatasetError(self.path, f"data/{key} rows {start}:{stop} cannot be read "
                                          f"({exc.__class__.__name__}: {_short(exc)})") from None


def _short(exc: BaseException, n: int = 160) -> str:
    s = " ".join(str(exc).split())
    return s if len(s) <= n else s[: n - 3] + "..."


def inspect_store(path: str | os.PathLike, need: tuple[str, ...] = ("state", "action")) -> StoreLayout:
    """Open ``path`` read-only and check it as the module doc says; ``need``: ``data/`` keys that must exist."""
    from afford_studio.data.replay import FORMAT, is_store

    p = Path(path)
    if not p.exists():
        raise DatasetError(p, "dataset does not exist")
    if not p.is_dir():
        raise DatasetError(p, "not a zarr store (a store is a folder; this is a file)")
    if not is_store(p):
        raise DatasetError(p, "not a zarr group (no .zgroup or zarr.json)")
    from afford_studio.data.integrity import check_chunks, check_store_files

    check_store_files(p)  # no FIFO / device / link out of the store / huge metadata file reaches zarr
    import zarr

    try:
        root = zarr.open_group(str(p), mode="r")
        attrs = dict(root.attrs)
        members = {k for k in ("data", "meta/episode_ends") if k in root}
    except Exception as exc:  # a damaged .zattrs / .zgroup / zarr.json
        raise DatasetError(p, f"not a readable zarr store ({exc.__class__.__name__}: {_short(exc)})") from None
    if members != {"data", "meta/episode_ends"}:
        raise DatasetError(p, "not a replay buffer (needs data/<key> arrays and meta/episode_ends)")
    try:
        shapes = {k: tuple(int(d) for d in a.shape) for k, a in root["data"].arrays()}
        dtypes = {k: str(a.dtype) for k, a in root["data"].arrays()}
        ends_arr = root["meta/episode_ends"]
        ends_shape = tuple(ends_arr.shape)
        ends = np.asarray(ends_arr[...]) if len(ends_shape) == 1 else None
    except Exception as exc:
        raise DatasetError(p, f"its arrays cannot be read ({exc.__class__.__name__}: {_short(exc)})") from None
    if ends is None:
        raise DatasetError(p, f"meta/episode_ends must be 1-D (one end per episode), got shape {ends_shape}")
    if not np.issubdtype(ends.dtype, np.integer):
        raise DatasetError(p, f"meta/episode_ends must hold integers, got {ends.dtype}")
    c = attrs.get("committed_episodes")
    if c is not None:
        if isinstance(c, bool) or not isinstance(c, int) or c < 0:
            raise DatasetError(p, f"root attribute committed_episodes must be a count, got {c!r}")
        ends = ends[:c]
    ends = ends.astype(np.int64)
    if len(ends) == 0:
        raise DatasetError(p, "holds no (committed) episodes")
    if ends[0] <= 0 or np.any(np.diff(ends) <= 0):
        raise DatasetError(p, f"meta/episode_ends must increase strictly from > 0, got {ends[:8].tolist()}")
    for k in need:
        if k not in shapes:
            raise DatasetError(p, f"lacks data/{k} (has {', '.join(f'data/{x}' for x in sorted(shapes)) or 'nothing'})")
    T = int(ends[-1])
    for k, s in shapes.items():
        if len(s) == 0 or s[0] < T:
            raise DatasetError(p, f"data/{k} has {s[0] if s else 0} rows but meta/episode_ends ends at {T}")
    for k in ("state", "action"):
        if k in shapes and len(shapes[k]) != 2:
            raise DatasetError(p, f"data/{k} has shape {shapes[k]}, expected (T, D)")
    if "point_cloud" in shapes:
        s = shapes["point_cloud"]
        if len(s) != 3 or s[2] < 3:
            raise DatasetError(p, f"data/point_cloud has shape {s}, expected (T, N, 3) or (T, N, 3 + C)")
    check_chunks(root, p, T, len(ends))  # a lost chunk of a store we wrote; an oversized chunk file
    layout = StoreLayout(p, root, ends, shapes, dtypes, attrs)
    if attrs.get("format") == FORMAT and not layout.ours:
        raise DatasetError(p, f"says it is an afford-studio store ({FORMAT}) but data/state is "
                              f"{shapes['state'][1]} wide and data/action {shapes['action'][1]} "
                              f"(ours are {OUR_STATE} and {OUR_ACTION})")
    return layout


def choose_episodes(layout: StoreLayout, episodes, default: int | None = None) -> list[int]:
    """The episode indices asked for (all, or the first ``default``, when none), each checked."""
    if episodes is None or len(episodes) == 0:
        n = layout.n_episodes if default is None else min(default, layout.n_episodes)
        return list(range(n))
    eps = [int(e) for e in episodes]
    bad = [e for e in eps if not 0 <= e < layout.n_episodes]
    if bad:
        raise DatasetError(layout.path, f"episodes {bad} not among the store's {layout.n_episodes} committed "
                                        f"episodes (0..{layout.n_episodes - 1})")
    return eps


def check_output(out: str | os.PathLike, src: str | os.PathLike, suffix: str | None = None,
                 replaceable=None, parent_must_exist: bool = True) -> Path:
    """Refuse an output path inside the source store, an existing folder, or an existing file that
    ``replaceable(path)`` does not recognise as an earlier output (and, with ``parent_must_exist``, a
    path whose folder does not exist); returns the resolved path."""
    from afford_studio.errors import UsageError

    o = Path(out)
    if len(os.fspath(o)) > 4096:
        raise UsageError(os.fspath(o)[:80] + "...", "path is too long")
    if suffix is not None and o.suffix != suffix:
        raise UsageError(o, f"the output must be a {suffix} file")
    res, s = o.resolve(), Path(src).resolve()
    if res == s or s in res.parents:
        raise UsageError(o, f"the output must not go inside the source store {src}")
    if o.is_symlink() or (o.exists() and not o.is_file()):
        raise UsageError(o, "exists and is not a regular file; refusing to replace it")
    if o.exists() and replaceable is not None and not replaceable(o):
        raise UsageError(o, "exists and is not an earlier output of this command; refusing to replace it")
    if res.parent.exists() and not res.parent.is_dir():
        raise UsageError(o, f"{res.parent} is not a folder")
    if parent_must_exist and not res.parent.is_dir():
        raise UsageError(o, f"its folder {res.parent} does not exist")
    return res
