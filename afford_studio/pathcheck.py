"""Outputs and inputs that overlap: an output written inside one of the command's inputs (a run folder
inside the dataset store it trains on, an eval report inside the checkpoint it evaluates) or an input
inside the output folder a command may replace. Both directions are refused before anything is written,
with one ``UsageError`` naming the option, the path and the input it overlaps.

Paths are compared after resolving symlinks (``a/link/x`` into ``b`` counts as inside ``b``). Standard
library only: every layer may import it.
"""

from __future__ import annotations

import os
from typing import Iterable

from afford_studio.errors import UsageError


def _real(p: str | os.PathLike) -> str:
    return os.path.realpath(os.fspath(p))


def _inside(child: str, parent: str) -> bool:
    return child == parent or os.path.commonpath([child, parent]) == parent


def check_disjoint(option: str, out: str | os.PathLike | None,
                   inputs: Iterable[tuple[str, str | os.PathLike | None]], out_is_folder: bool = True) -> None:
    """Refuse ``out`` (given as ``option``) when it lies inside one of ``inputs`` ((option, path) pairs;
    None entries are skipped) or, for an output folder (``out_is_folder``), when an input lies inside it."""
    if out is None:
        return
    o = _real(out)
    for name, path in inputs:
        if path is None or not os.path.exists(os.fspath(path)):
            continue
        i = _real(path)
        if _inside(o, i):
            raise UsageError(option, f"{out} lies inside {name} {path}; refusing to write into an input "
                                     f"(choose another {option})")
        if out_is_folder and _inside(i, o):
            raise UsageError(option, f"{name} {path} lies inside {out}; refusing to write over an input "
                                     f"(choose another {option})")


def check_output_file(option: str, out: str | os.PathLike | None) -> None:
    """Refuse, before any work, an output file the command could not replace at its end: an existing
    folder, FIFO or device at that path (a FIFO would block the write, a folder makes it fail after the
    whole run), or a parent that is a file."""
    import stat

    if out is None:
        return
    p = os.fspath(out)
    try:
        st = os.stat(p)
    except (FileNotFoundError, NotADirectoryError):
        parent = os.path.dirname(os.path.abspath(p))
        while parent and not os.path.exists(parent) and os.path.dirname(parent) != parent:
            parent = os.path.dirname(parent)
        if os.path.exists(parent) and not os.path.isdir(parent):
            raise UsageError(option, f"{out}: {parent} is not a folder") from None
        return
    except OSError as exc:
        raise UsageError(option, f"{out}: {exc.strerror or exc}") from None
    if not stat.S_ISREG(st.st_mode):
        kind = "a folder" if stat.S_ISDIR(st.st_mode) else "a FIFO" if stat.S_ISFIFO(st.st_mode) else "not a regular file"
        raise UsageError(option, f"{out} is {kind}; the output is written as a file there")


#: bytes of an existing output read to tell whether the command wrote it
HEAD_BYTES = 64 * 1024


def check_replaceable(option: str, out: str | os.PathLike | None, ours, what: str) -> None:
    """Refuse an existing regular file at ``out`` that this command did not write earlier: ``ours(head)``
    (the first ``HEAD_BYTES`` bytes) tells the command's own output (an earlier report, replaced as the
    README says) from anything else (a user's notes, a config, a scene file), which is never clobbered.
    Call after ``check_output_file`` (a folder, FIFO or device never gets here)."""
    import stat

    if out is None:
        return
    p = os.fspath(out)
    try:
        st = os.stat(p)
    except OSError:
        return  # missing: nothing to clobber
    if not stat.S_ISREG(st.st_mode):
        return
    try:
        with open(p, "rb") as f:
            head = f.read(HEAD_BYTES)
    except OSError as exc:
        raise UsageError(option, f"{out}: {exc.strerror or exc}") from None
    if not ours(head):
        raise UsageError(option, f"{out} exists and is not {what}; refusing to replace it (move it away or "
                                 f"choose another {option})")


def check_distinct(outputs: Iterable[tuple[str, str | os.PathLike | None]]) -> None:
    """Refuse two output options naming the same file (after resolving links): the second write would
    replace the first."""
    seen: dict[str, str] = {}
    for option, out in outputs:
        if out is None:
            continue
        r = _real(out)
        if r in seen:
            raise UsageError(option, f"{out} is also the {seen[r]} output; give each output its own file")
        seen[r] = option


def check_writable_folder(option: str, folder: str | os.PathLike) -> None:
    """Refuse an output folder the command could not write its files into at the end: an existing path
    that is not a folder, or one without write permission (checked with ``os.access``, which a root user
    passes)."""
    p = os.fspath(folder)
    probe = p
    while probe and not os.path.exists(probe) and os.path.dirname(os.path.abspath(probe)) != os.path.abspath(probe):
        probe = os.path.dirname(os.path.abspath(probe))
    if os.path.exists(probe) and not os.path.isdir(probe):
        raise UsageError(option, f"{folder}: {probe} is not a folder")
    if os.path.isdir(probe) and not os.access(probe, os.W_OK | os.X_OK):
        raise UsageError(option, f"{folder}: {probe} is not writable")
