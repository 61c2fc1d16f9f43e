"""One home for how the project writes files: atomic writes, JSON of numpy types, a lock between processes.

Every file the project writes goes through here so a crash (kill -9, full disk) never leaves a half-written
file under its final name:

* :func:`atomic_write_bytes` / :func:`atomic_write_text` / :func:`atomic_write_json` write a uniquely named
  temp file in the target's folder, ``fsync`` it, ``os.replace`` it over the target and ``fsync`` the folder.
* :func:`atomic_folder` builds a folder under a temp name and swaps it in whole (scene folders, memory entries).
* :func:`to_jsonable` / :func:`json_default` turn numpy arrays and scalars (and paths) into plain JSON.
* :class:`FileLock` serializes writers of the same thing across processes (``fcntl.flock`` on a lock file).

The folder layer sits below everything else: it imports only the standard library and numpy.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

__all__ = [
    "FileLock",
    "LockTimeout",
    "atomic_folder",
    "atomic_write_bytes",
    "atomic_write_json",
    "atomic_write_text",
    "fsync_dir",
    "json_default",
    "to_jsonable",
]


# ---------------------------------------------------------------------- JSON of numpy types
def json_default(o: Any) -> Any:
    """``json.dumps(default=...)`` hook: numpy arrays / scalars / bools and paths become plain JSON."""
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, (np.integer, np.floating)):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def to_jsonable(x: Any) -> Any:
    """A deep copy of ``x`` made only of dict / list / str / int / float / bool / None."""
    if isinstance(x, dict):
        return {str(k): to_jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [to_jsonable(v) for v in x]
    if isinstance(x, (str, int, float, bool)) or x is None:
        return x
    return to_jsonable(json_default(x))


# ---------------------------------------------------------------------- atomic files
def fsync_dir(folder: Path) -> None:
    """Make a rename inside ``folder`` durable (no-op where directories cannot be opened)."""
    try:
        fd = os.open(str(folder), os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_bytes(path: Path | str, data: bytes, mode: int = 0o644) -> Path:
    """Write ``data`` to ``path`` so readers see the old file or the new one, never a part of either."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    fsync_dir(path.parent)
    return path


def atomic_write_text(path: Path | str, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: Path | str, obj: Any, indent: int | None = 1, sort_keys: bool = False) -> Path:
    """JSON with numpy types allowed (see :func:`json_default`), written atomically, newline-terminated."""
    text = json.dumps(obj, indent=indent, sort_keys=sort_keys, default=json_default, allow_nan=True)
    return atomic_write_text(path, text + "\n")


def atomic_write_with(path: Path | str, write: Callable[[Path], None]) -> Path:
    """Atomic write for libraries that want a file name (safetensors, PIL): ``write(tmp)`` then rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    tmp_p = Path(tmp)
    try:
        write(tmp_p)
        with open(tmp_p, "rb") as f:
            os.fsync(f.fileno())
        os.chmod(tmp_p, 0o644)
        os.replace(tmp_p, path)
    except BaseException:
        tmp_p.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)
    return path


@contextlib.contextmanager
def atomic_folder(folder: Path | str) -> Iterator[Path]:
    """Build a folder under a temp name; on success it replaces ``folder`` whole, on error it vanishes.

    ``with atomic_folder(dst) as tmp: (tmp / "a.json").write_text(...)``. An existing ``folder`` is moved
    aside first and removed only after the new one is in place, so a crash leaves one complete folder
    (or, in the tiny window between the two renames, the old one under ``.<name>.old-*``).
    """
    folder = Path(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    remove_dead_partials(folder)
    tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", suffix=".tmp", dir=folder.parent))
    owner = tmp.with_name(tmp.name + ".pid")  # who builds it: a later call removes it if that process died
    try:
        owner.write_text(str(os.getpid()))
        yield tmp
        old = None
        if folder.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{folder.name}.old-", dir=folder.parent))
            os.rmdir(old)
            os.replace(folder, old)
        os.replace(tmp, folder)
        fsync_dir(folder.parent)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    finally:
        owner.unlink(missing_ok=True)


def remove_dead_partials(folder: Path | str) -> list[str]:
    """Remove what a killed ``atomic_folder(folder)`` left beside ``folder``: a temp folder
    ``.<name>.<random>.tmp`` whose owner file ``.<name>.<random>.tmp.pid`` names a process that no longer
    runs (and the owner file). Only that pair is touched: a temp-looking folder without an owner file, a
    link, or one whose process is alive is kept. Returns the names removed."""
    folder = Path(folder)
    done: list[str] = []
    try:
        owners = list(folder.parent.glob(f".{glob_escape(folder.name)}.*.tmp.pid"))
    except OSError:
        return done
    for owner in owners:
        tmp = owner.with_name(owner.name[: -len(".pid")])
        try:
            if owner.is_symlink() or not owner.is_file() or owner.stat().st_size > 32:
                continue
            pid = int(owner.read_text().strip())
        except (OSError, ValueError):
            continue
        if pid <= 0 or pid_alive(pid):
            continue
        if tmp.is_dir() and not tmp.is_symlink():
            shutil.rmtree(tmp, ignore_errors=True)
            done.append(tmp.name)
        owner.unlink(missing_ok=True)
    return done


def glob_escape(name: str) -> str:
    import glob

    return glob.escape(name)


def pid_alive(pid: int) -> bool:
    """Whether a process with this id runs (one we may not signal counts as running)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


# ---------------------------------------------------------------------- a lock between processes
class LockTimeout(TimeoutError):
    """Another process holds the lock for longer than the caller wanted to wait."""


class FileLock:
    """An exclusive, process-wide lock on ``path`` (``fcntl.flock``), released when the holder exits.

    Re-entrant within one object (a nested ``with`` of the same lock does not deadlock). The lock file is
    created if needed and never deleted (deleting it would let two processes lock two different inodes).
    """

    def __init__(self, path: Path | str, timeout: float | None = 60.0, poll: float = 0.05):
        self.path = Path(path)
        self.timeout = timeout
        self.poll = poll
        self._fd: int | None = None
        self._depth = 0

    def acquire(self) -> "FileLock":
        if self._depth:
            self._depth += 1
            return self
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:  # never through a symlink: a dangling one would create its target wherever it points
            fd = os.open(str(self.path), os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK, 0o644)
        except OSError as e:
            if e.errno == errno.ELOOP:
                from afford_studio.errors import AffordStudioError

                raise AffordStudioError(self.path, "the lock file is a symlink; refusing to lock through it "
                                                   "(remove it)") from None
            raise
        import stat

        if not stat.S_ISREG(os.fstat(fd).st_mode):
            os.close(fd)
            from afford_studio.errors import AffordStudioError

            raise AffordStudioError(self.path, "the lock file is not a regular file; refusing to lock (remove it)")
        start = time.monotonic()
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except OSError as e:
                if e.errno not in (errno.EAGAIN, errno.EACCES):
                    os.close(fd)
                    raise
                if self.timeout is not None and time.monotonic() - start > self.timeout:
                    os.close(fd)
                    raise LockTimeout(f"{self.path}: still locked by another process after {self.timeout:.0f} s")
                time.sleep(self.poll)
        self._fd = fd
        self._depth = 1
        return self

    def release(self) -> None:
        if not self._depth:
            return
        self._depth -= 1
        if self._depth == 0 and self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    @property
    def held(self) -> bool:
        return self._depth > 0

    def __enter__(self) -> "FileLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
