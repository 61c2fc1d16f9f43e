"""One base error for every bad input the project refuses: it names the file (or argument) and the problem.

Every loader (scene folders, memory entries and index, checkpoints, datasets, command-line arguments) raises
a subclass of :class:`AffordStudioError`, so callers handle bad input in one place: the CLI prints
``afford-studio <cmd>: <file>: <problem>`` on one line and exits with code 2; the studio shows the same
text as a notification and keeps its previous state. Anything else that escapes is a bug, not bad input.

Standard library only: every layer may import it.
"""

from __future__ import annotations

import os
from typing import Any


class AffordStudioError(Exception):
    """A refused input. ``AffordStudioError(path, problem)`` or ``AffordStudioError(message)``.

    ``path`` is the file, folder or argument at fault ("" when the message alone says it); ``problem``
    what is wrong with it. ``str(err)`` is ``"<path>: <problem>"``.
    """

    def __init__(self, path: str | os.PathLike | None = None, problem: str | None = None, *args: Any):
        if problem is None:  # single-message form: CheckpointError("...")
            self.path, self.problem = "", str(path if path is not None else "")
            super().__init__(self.problem, *args)
        else:
            self.path, self.problem = os.fspath(path) if path is not None else "", str(problem)
            super().__init__(f"{self.path}: {self.problem}" if self.path else self.problem, *args)


class UsageError(AffordStudioError, ValueError):
    """Command-line arguments that cannot work together (a missing option, a refused output folder)."""


class UnknownName(UsageError, KeyError):
    """A name that is not one of the known choices (a task, a category, an encoder). A ``KeyError`` too,
    for callers that look names up, but printed as plain text (``KeyError`` quotes its message)."""

    def __str__(self) -> str:
        return Exception.__str__(self)


class DatasetError(AffordStudioError, ValueError):
    """A demonstration dataset (zarr store) that is missing, not a replay store, or holds no episodes."""


class ResourceLimitError(AffordStudioError, ValueError):
    """An input larger than the documented limits (image pixels, JSON size or depth)."""


# Limits shared by the loaders (documented in the README's "Robustness" section).
MAX_IMAGE_PIXELS = 40_000_000  # 40 MP per image (a 8K x 5K frame); checked from the PNG header before decoding
MAX_JSON_BYTES = 16 * 1024 * 1024  # 16 MiB per JSON file (camera, meta, entry, index, session)
MAX_JSON_DEPTH = 64  # nesting depth of a JSON document
MAX_PATH_CHARS = 4096  # PATH_MAX on Linux


def json_depth_ok(obj: Any, limit: int = MAX_JSON_DEPTH) -> bool:
    """True when ``obj`` (parsed JSON) nests at most ``limit`` levels (iterative: no recursion error)."""
    stack = [(obj, 1)]
    while stack:
        o, d = stack.pop()
        if d > limit:
            return False
        if isinstance(o, dict):
            stack.extend((v, d + 1) for v in o.values())
        elif isinstance(o, list):
            stack.extend((v, d + 1) for v in o)
    return True


def check_regular_file(path: str | os.PathLike, error: type[AffordStudioError] = AffordStudioError,
                       root: str | os.PathLike | None = None) -> None:
    """Refuse, before anything is opened, a path that is not a regular file after symlinks (a folder, a
    FIFO whose reader would block, ``/dev/zero`` that never ends) and, with ``root``, one whose resolved
    location lies outside the resolved ``root``. ``error(path, problem)``; a missing file passes."""
    import stat

    p = os.fspath(path)
    try:
        st = os.stat(p)
    except FileNotFoundError:
        if os.path.islink(p):
            raise error(p, "is a dangling symlink") from None
        return
    except OSError as exc:
        raise error(p, f"cannot be read ({exc.strerror or exc})") from None
    if not stat.S_ISREG(st.st_mode):
        kind = "a folder" if stat.S_ISDIR(st.st_mode) else "a FIFO" if stat.S_ISFIFO(st.st_mode) else \
            "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode) else "a special file"
        raise error(p, f"is {kind}, not a file")
    if root is not None:
        real, top = os.path.realpath(p), os.path.realpath(os.fspath(root))
        if os.path.commonpath([real, top]) != top:
            raise error(p, f"resolves to {real}, outside {top}")


def load_json_file(path: str | os.PathLike, error: type[AffordStudioError] = AffordStudioError,
                   max_bytes: int = MAX_JSON_BYTES, max_depth: int = MAX_JSON_DEPTH) -> Any:
    """Read and parse a JSON file within the size/depth limits; every failure is ``error(path, problem)``.

    Numbers too long for a float (``1e400``) parse as ``inf`` and integers of more than 4300 digits are
    refused by Python itself; both become the typed error here or in the caller's finite-number checks.
    """
    import json

    p = os.fspath(path)
    if len(p) > MAX_PATH_CHARS:
        raise error(p[:80] + "...", f"path is {len(p)} characters long (limit {MAX_PATH_CHARS})")
    try:
        size = os.stat(p).st_size
    except FileNotFoundError:
        raise error(p, "file is missing") from None
    except OSError as exc:
        raise error(p, f"cannot be read ({exc.strerror or exc})") from None
    if not os.path.isfile(p):
        check_regular_file(p, error)  # names what it is instead (a folder, a FIFO, a device)
        raise error(p, "not a file")
    if size > max_bytes:
        raise error(p, f"is {size} bytes, larger than the {max_bytes} byte limit for JSON files")
    try:
        with open(p, "rb") as f:
            text = f.read(max_bytes + 1).decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(p, f"not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except OSError as exc:
        raise error(p, f"cannot be read ({exc.strerror or exc})") from None
    # Cheap pre-check so a document nested 100k deep never reaches the recursive parser.
    depth = cur = 0
    for ch in (text if text.count("[") + text.count("{") > max_depth else ""):
        if ch in "[{":
            cur += 1
            if cur > depth:
                depth = cur
                if depth > max_depth:
                    raise error(p, f"JSON nested deeper than {max_depth} levels")
        elif ch in "]}":
            cur -= 1
    try:
        return json.loads(text)
    except (json.JSONDecodeError, ValueError, RecursionError) as exc:
        raise error(p, f"not valid JSON ({exc})") from None
