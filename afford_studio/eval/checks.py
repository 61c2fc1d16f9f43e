"""Checks every evaluation command makes before its first episode, so a bad input is one line and exit 2
instead of a crash inside every episode (or, for ``eval-suite``, inside the tenth cell an hour in).

* :func:`check_counts` -- episodes, workers, slots >= 1; a control-step limit >= 0; a noise seed >= 0.
* :func:`check_eval_memory` -- an affordance memory folder for ``--affordance transfer``: a folder, our
  format, ``index.json`` a regular file inside it, and at least one readable entry of the task.
* :func:`check_suite_inputs` -- the whole ``eval-suite`` plan: the checkpoint patterns' fields, the output
  folder, the resume file, and every checkpoint and memory of every cell that will run, each opened and
  checked once.
* :func:`load_suite_json` -- ``OUT/suite.json`` of an earlier call (``--resume``), bounded and checked.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

from afford_studio.errors import AffordStudioError, UsageError


def _head_is(pattern: bytes):
    import re

    rx = re.compile(pattern)
    return lambda head: bool(rx.match(head))


#: the first bytes of each report the evaluation commands write (what ``check_replaceable`` may replace)
EVAL_JSON_HEAD = _head_is(rb'\s*\{\s*"cell"\s*:')
EVAL_MD_HEAD = _head_is(rb"\| Task \| Variant \| Split \| Level \| Success \(ours\) \|")
SUITE_JSON_HEAD = _head_is(rb'\s*\{\s*"cells"\s*:')
SUITE_MD_HEAD = _head_is(rb"# .*\n\nSuccess rate in percent with the 95% Wilson score interval")
SPATIAL_JSON_HEAD = _head_is(rb'(?s)\s*\{\s*"task"\s*:.*"positions"\s*:')
RRD_HEAD = _head_is(rb"RRF")
#: a PNG spatial-map wrote (its tEXt "Software" chunk, written before the image data)
SPATIAL_PNG_TAG = b"afford-studio spatial-map"
SPATIAL_PNG_HEAD = lambda head: head.startswith(b"\x89PNG") and SPATIAL_PNG_TAG in head  # noqa: E731


def check_counts(episodes: int, workers: int, max_steps: int = 0, slots: int = 1, seed: int | None = None) -> None:
    for opt, v, lo in (("--episodes", episodes, 1), ("--workers", workers, 1), ("--slots", slots, 1),
                       ("--max-steps", max_steps, 0)):
        if isinstance(v, bool) or not isinstance(v, int) or v < lo or v > 1 << 31:
            raise UsageError(opt, f"must be an integer in [{lo}, {1 << 31}], got {v!r}")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 1 << 31):
        raise UsageError("--seed", f"must be an integer in [0, {(1 << 31) - 1}], got {seed!r}")


def check_eval_memory(memory: str | Path, task: str, option: str = "--memory") -> None:
    """Refuse a memory that every transfer of an episode of ``task`` would fail on."""
    from afford_studio.affordance.memory import AffordanceMemory, MemoryFolderError, is_memory_folder
    from afford_studio.errors import check_regular_file

    p = Path(memory)
    if not p.exists():
        raise MemoryFolderError(p, "affordance memory does not exist")
    if not p.is_dir():
        raise MemoryFolderError(p, "not a folder (an affordance memory is a folder)")
    idx = p / "index.json"
    if idx.exists() or idx.is_symlink():
        check_regular_file(idx, MemoryFolderError, root=p)  # a FIFO, /dev/zero, a link out: never read
    if not is_memory_folder(p):
        raise MemoryFolderError(p, "not an afford-studio memory (no index.json of ours, no entries/)")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mem = AffordanceMemory(p, create=False)
    if not mem.by_task(task):
        have = ", ".join(mem.tasks()) or "no readable entry"
        raise UsageError(option, f"{p} holds no entry of task {task} (it has {have}); every transfer would fail")


def load_suite_json(path: Path) -> dict[str, Any]:
    """The report of an earlier ``eval-suite`` call: a JSON object whose ``cells`` are cell objects (id,
    rate, episodes); anything else is one ``UsageError`` naming the file (move it away or pass
    ``--no-resume``)."""
    from afford_studio.errors import load_json_file
    from afford_studio.eval.episode import EpisodeResult

    d = load_json_file(path, UsageError)
    hint = "; move it away or pass --no-resume"
    if not isinstance(d, dict) or not isinstance(d.get("cells", []), list):
        raise UsageError(path, f"not an eval-suite report (an object with a list of cells){hint}")
    for i, c in enumerate(d.get("cells", [])):
        ok = (isinstance(c, dict) and isinstance(c.get("id"), str) and isinstance(c.get("rate", {}), dict)
              and isinstance(c.get("episodes", []), list))
        if ok and not c.get("skipped"):
            rate = c.get("rate", {})
            ok = all(isinstance(rate.get(k, 0), int) and not isinstance(rate.get(k, 0), bool)
                     for k in ("n", "errors", "successes"))
            try:
                [EpisodeResult.from_dict(e) for e in c.get("episodes", [])]
            except Exception:  # any malformed episode record
                ok = False
        if not ok:
            raise UsageError(path, f"cell {i} is not an eval-suite cell{hint}")
    return d


def _format(pattern: str, option: str, **fields) -> str:
    try:
        return pattern.format(**fields)
    except (KeyError, IndexError, ValueError, AttributeError) as exc:
        raise UsageError(option, f"{pattern!r} cannot be filled ({exc.__class__.__name__}: {exc}); its fields "
                                 f"are {{root}}, {{setting}}, {{task}}, {{variant}}") from None


def _holds_weights(p: Path) -> bool:
    """Whether a checkpoint folder (or file) holds something training writes: weights or their pointers."""
    if p.is_file() or p.is_symlink():
        return p.exists() or p.is_symlink()
    return p.is_dir() and any((p / n).exists() or (p / n).is_symlink()
                              for n in ("policy.safetensors", "policy.json", "latest.json", "state.json"))


def _check_one(ckpt: str | Path) -> None:
    """Open and check one checkpoint (``check_checkpoint``; a routed one's ``routes.json`` and every member as
    well): its refusal is one typed error naming it."""
    from afford_studio.policy.routing import check_routed

    try:
        check_routed(ckpt)
    except AffordStudioError:
        raise
    except Exception as exc:  # a loader failure the checkpoint checks do not type yet
        raise UsageError(ckpt, f"checkpoint cannot be loaded ({exc.__class__.__name__}: {exc})") from None


def check_suite_inputs(plan, checkpoints: str, pattern: str, memory: str | None, affordance: str, out: str,
                       resume: bool, find_checkpoint, row_variant, resolve_source) -> None:
    """Everything ``eval-suite`` will read, checked before it writes anything or runs an episode.

    ``plan``: its cells; ``find_checkpoint(pattern, root, cell)`` / ``row_variant(cell, ckpt)``: the suite's
    own lookups, so the cells checked are exactly the cells that will run; ``resolve_source``: the eval
    command's (``eval.commands.resolve_source``), passed in so this module stays below the commands.
    """
    from afford_studio.policy.variants import sharing_network, uses_affordance

    from afford_studio.assets.splits import normalize_task

    for c in plan:
        if normalize_task(c.task) != c.task:
            raise UsageError("--tasks", f"write the task as {normalize_task(c.task)}, not {c.task!r}")
    fields = dict(root=checkpoints, setting="object", task="OpenDoor", variant="dp3")
    _format(pattern, "--pattern", **fields)
    if memory:
        _format(memory, "--memory", **fields)
    o = Path(out)
    if o.exists() and not o.is_dir():
        raise UsageError(o, "exists and is not a folder; --out is the suite's output folder")
    if resume and ((o / "suite.json").exists() or (o / "suite.json").is_symlink()):
        load_suite_json(o / "suite.json")
    from afford_studio.pathcheck import check_disjoint, check_output_file, check_replaceable, check_writable_folder

    check_writable_folder("--out", o)
    for name, head, what in (("suite.json", SUITE_JSON_HEAD, "an eval-suite report"),
                             ("suite.md", SUITE_MD_HEAD, "an eval-suite Markdown report")):
        check_output_file("--out", o / name)  # a folder or FIFO there would fail or block the last write
        check_replaceable("--out", o / name, head, what)
    checked: set[str] = set()
    memories: set[tuple[str, str]] = set()
    inputs: list[tuple[str, str]] = []
    for c in plan:
        ckpt = find_checkpoint(pattern, checkpoints, c)
        if ckpt is None:
            # listed as not run when training has not written a policy yet; a folder that holds weights the
            # lookup could not use is a broken checkpoint, not a missing one: check it to say why
            for net in sharing_network(c.network):
                p = Path(_format(pattern, "--pattern", root=checkpoints, setting=c.setting, task=c.task, variant=net))
                if _holds_weights(p):
                    _check_one(p)
            continue
        if ckpt not in checked:
            _check_one(ckpt)
            checked.add(ckpt)
            inputs.append(("checkpoint", ckpt))
        variant = row_variant(c, ckpt)
        resolve_source("checkpoint", ckpt, variant, "default")  # the row's variant and the checkpoint's network agree
        if affordance != "transfer" or not memory or not uses_affordance(variant):
            continue
        mem = _format(memory, "--memory", root=checkpoints, setting=c.setting, task=c.task, variant=c.network)
        if Path(mem).exists() and (mem, c.task) not in memories:  # a missing memory: the cell is listed as not run
            check_eval_memory(mem, c.task, "--memory")
            memories.add((mem, c.task))
            inputs.append(("memory", mem))
    # the reports are written into --out: never inside a checkpoint or a memory a cell reads
    check_disjoint("--out", o, inputs, out_is_folder=False)
