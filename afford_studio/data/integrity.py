"""The files of a replay store, checked before zarr reads them: nothing that would hang, never end, escape
the store, or silently read back as zeros.

zarr reads a missing chunk file as the array's fill value, so a store that lost a chunk (a copy cut short,
a file deleted by hand) would otherwise export and train on rows of zeros. Two checks, both cheap (one
directory walk and one ``stat`` per chunk of the committed rows):

* :func:`check_store_files` -- every entry under the store folder is a regular file or a folder (no FIFO,
  device or socket: a FIFO chunk blocks the reader forever, ``/dev/zero`` never ends), every symlink
  resolves inside the store, and every metadata file (``.zarray``, ``.zattrs``, ``.zgroup``,
  ``zarr.json``) is at most :data:`MAX_METADATA_BYTES`.
* :func:`check_chunks` -- every chunk file that holds a committed row is at most the size its chunk can
  compress to (a huge or sparse file where a chunk should be is refused before it is read) and, in a store
  whose writer recorded that it writes every chunk (root attribute ``chunks: "complete"``, set by
  :class:`afford_studio.data.replay.ReplayWriter` and kept by ``dataset export --format dp-zarr2``), is
  present. Stores of other tools (zarr skips chunks equal to the fill value) are only size-checked.

Every refusal is a ``ReplayFormatError`` (a ``DatasetError``) naming the store and the array or file.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import os
import stat
from pathlib import Path
from typing import Iterator

from afford_studio.errors import DatasetError

#: root attribute value that says every chunk of the committed rows was written (see the module doc)
CHUNKS_ATTR, CHUNKS_COMPLETE = "chunks", "complete"
#: metadata files zarr reads whole; a root ``.zattrs`` with 100k episode infos is ~30 MB
MAX_METADATA_BYTES = 256 * 1024 * 1024
METADATA_NAMES = (".zarray", ".zattrs", ".zgroup", ".zmetadata", "zarr.json")


class ReplayFormatError(DatasetError):
    """A store that is not (or not compatibly) a replay buffer; the message names the path and the problem.
    (Defined here, below the replay buffer, which re-exports it.)"""


def _error(path, problem):
    return ReplayFormatError(path, problem)


@contextlib.contextmanager
def all_chunks_written() -> Iterator[None]:
    """Within this block zarr writes every chunk, also one equal to the fill value (zarr 3 skips those by
    default), so a missing chunk file always means a lost one. zarr reads the setting when an array object is
    created or opened: create / open the arrays inside the block."""
    import zarr

    with zarr.config.set({"array.write_empty_chunks": True}):
        yield


def _kind(mode: int) -> str:
    return ("a FIFO" if stat.S_ISFIFO(mode) else "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode)
            else "a socket" if stat.S_ISSOCK(mode) else "a special file")


def check_store_files(store: str | os.PathLike) -> None:
    """Walk ``store`` (never following a link) and refuse what the module doc lists."""
    top = os.path.realpath(os.fspath(store))
    for dirpath, dirnames, filenames in os.walk(top):
        for name in dirnames + filenames:
            p = os.path.join(dirpath, name)
            try:
                st = os.lstat(p)
            except OSError as exc:
                raise _error(p, f"cannot be read ({exc.strerror or exc})") from None
            if stat.S_ISLNK(st.st_mode):
                real = os.path.realpath(p)
                if os.path.commonpath([real, top]) != top:
                    raise _error(p, f"is a symlink to {real}, outside the store {top}; refusing to read it")
                try:
                    st = os.stat(p)
                except OSError:
                    raise _error(p, "is a dangling symlink inside the store") from None
                if stat.S_ISDIR(st.st_mode):
                    continue  # os.walk does not descend into it; its target lies inside the store anyway
            if stat.S_ISDIR(st.st_mode):
                continue
            if not stat.S_ISREG(st.st_mode):
                raise _error(p, f"is {_kind(st.st_mode)}, not a file; refusing to read the store")
            if name in METADATA_NAMES and st.st_size > MAX_METADATA_BYTES:
                raise _error(p, f"is {st.st_size} bytes, larger than the {MAX_METADATA_BYTES} byte limit for "
                                f"zarr metadata")


def _chunk_limit(a) -> int:
    """The most bytes a chunk file of ``a`` can hold: its raw size plus codec headers (Blosc adds 16 bytes
    and at most one header per block; anything far above that is not a chunk zarr wrote)."""
    import numpy as np

    raw = int(np.dtype(a.dtype).itemsize) * math.prod(int(c) for c in a.chunks)
    return 2 * raw + 65536


def _plain_blosc(a) -> bool:
    """Whether each chunk file of ``a`` is one Blosc frame of the raw chunk bytes (zarr 2 metadata with a
    Blosc compressor and no filters: how our writer and Diffusion Policy / DP3 store arrays)."""
    md = a.metadata
    comp = getattr(md, "compressor", None)
    if comp is None or getattr(md, "filters", None):
        return False
    return getattr(comp, "codec_id", None) == "blosc"


def _check_blosc_frame(p: Path, size: int, raw: int, name: str) -> None:
    """A Blosc frame records its compressed length (bytes 12-16) and its raw length (bytes 4-8): a file cut
    short or grown, or a frame of another array, is refused before the decoder reads past its end (numcodecs
    does not always notice a truncated frame and may return garbage)."""
    import struct

    with open(p, "rb") as f:
        head = f.read(16)
    if len(head) < 16:
        raise _error(p, f"is {size} bytes, shorter than a Blosc header: a damaged chunk of {name}")
    nbytes, cbytes = struct.unpack("<I", head[4:8])[0], struct.unpack("<I", head[12:16])[0]
    if cbytes != size or nbytes != raw:
        raise _error(p, f"is a damaged chunk of {name}: its Blosc header says {cbytes} compressed / {nbytes} raw "
                        f"bytes, the file has {size} and a chunk {raw}")


def check_array_chunks(store: str | os.PathLike, name: str, a, rows: int | None, complete: bool) -> None:
    """Check the chunk files of ``a`` (the array ``name`` of the store) that hold rows ``0:rows`` (all rows
    when ``rows`` is None): regular files within the size a chunk can have and, with ``complete``, present."""
    if a.ndim == 0:
        return
    shape, chunks = tuple(int(s) for s in a.shape), tuple(int(c) for c in a.chunks)
    n0 = shape[0] if rows is None else max(0, min(int(rows), shape[0]))
    if n0 == 0 or any(s == 0 for s in shape[1:]):
        return
    grid = [range(math.ceil(n0 / chunks[0]))] + [range(math.ceil(s / c)) for s, c in zip(shape[1:], chunks[1:])]
    base = Path(store) / a.path
    limit = _chunk_limit(a)
    blosc = _plain_blosc(a)
    import numpy as np

    raw = int(np.dtype(a.dtype).itemsize) * math.prod(chunks)
    for idx in itertools.product(*grid):
        key = a.metadata.encode_chunk_key(idx)
        p = base / key
        try:
            st = os.stat(p)
        except FileNotFoundError:
            if complete:
                lo, hi = idx[0] * chunks[0], min(n0, (idx[0] + 1) * chunks[0])
                raise _error(store, f"{name}: chunk {key} (rows {lo}:{hi}) is missing; the writer wrote every "
                                    f"chunk, so the store lost it (it would read back as zeros)") from None
            continue
        except OSError as exc:
            raise _error(p, f"cannot be read ({exc.strerror or exc})") from None
        if not stat.S_ISREG(st.st_mode):
            raise _error(p, f"is {'a folder' if stat.S_ISDIR(st.st_mode) else _kind(st.st_mode)}, not a chunk file")
        if st.st_size > limit:
            raise _error(p, f"is {st.st_size} bytes; a chunk of {name} holds at most {limit}: not a chunk "
                            f"zarr wrote, refusing to read it")
        if blosc:
            _check_blosc_frame(p, st.st_size, raw, name)


def chunks_complete(root) -> bool:
    """Whether the store's writer recorded that it writes every chunk."""
    try:
        return root.attrs.get(CHUNKS_ATTR) == CHUNKS_COMPLETE
    except Exception:
        return False


def check_chunks(root, store: str | os.PathLike, frames: int, episodes: int) -> None:
    """Check the chunks of every ``data/`` array (rows ``0:frames``) and ``meta/`` array (rows
    ``0:episodes``) of the opened store ``root`` at ``store``."""
    complete = chunks_complete(root)
    for group, rows in (("data", frames), ("meta", episodes)):
        try:
            arrays = list(root[group].arrays()) if group in root else []
        except Exception as exc:  # a damaged .zarray / .zattrs of one of its arrays
            raise _error(store, f"{group}/: its zarr metadata cannot be read ({exc.__class__.__name__}: "
                                f"{' '.join(str(exc).split())[:160]})") from None
        for name, a in arrays:
            check_array_chunks(store, f"{group}/{name}", a, rows, complete)


def check_scene_chunks(root, store: str | os.PathLike, group) -> None:
    """Check the chunks of one first-frame scene group (``scenes/ep_*``: color, depth, mask)."""
    complete = chunks_complete(root)
    for name, a in group.arrays():
        check_array_chunks(store, f"{group.path}/{name}", a, None, complete)


def read_array(a, store: str | os.PathLike, name: str, rows: int | None = None):
    """``a[:rows]`` (everything when ``rows`` is None) as a numpy array; a chunk the codec cannot decode (a
    truncated or overwritten file) is one ``ReplayFormatError`` naming the store and the array, instead of
    whatever numcodecs / zarr raise for it."""
    import numpy as np

    try:
        return np.asarray(a[...] if rows is None else a[:rows])
    except MemoryError:
        raise
    except Exception as exc:  # numcodecs / zarr raise RuntimeError, ValueError, TypeError ... for a bad chunk
        raise _error(store, f"{name} cannot be read ({exc.__class__.__name__}: "
                            f"{' '.join(str(exc).split())[:160]}); a chunk file is damaged") from None
