"""``afford-studio eval-suite``: the paper's three tables (object-specific, unified, ablation) in one call.

The plan (``suite_cells``) lists one cell per table row and column; each cell finds its checkpoint by a
folder pattern (``_find_checkpoint``), runs its episodes through the same ``run_episodes`` as ``eval``
(identical noise seeds in every cell), and is written to ``OUT/suite.json`` as soon as it finishes, so a
later call with ``--resume`` goes on where this one stopped.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path
from typing import Literal, Optional

from afford_studio.assets.splits import SPLITS, task_splits
from afford_studio.eval.commands import AffordanceChoice, Backend, resolve_source
from afford_studio.eval.episode import PostureMode
from afford_studio.eval.stats import ABLATION_TASK, PAPER_TASKS, Rate
from afford_studio.io import atomic_write_json, atomic_write_text
from afford_studio.policy.variants import sharing_network, uses_affordance
from afford_studio.seeds import EVAL_SEED

@dataclasses.dataclass(frozen=True)
class SuiteCell:
    table: str
    task: str
    variant: str  # the row: dp3 / afforddp / contact / contact_traj, or a row folder's name (``rows``)
    network: str  # checkpoint folder variant name used in the pattern
    setting: str  # object / unified
    split: str
    level: str


DEFAULT_ROWS = ("dp3", "afforddp")


def suite_cells(tables: tuple[str, ...], tasks: tuple[str, ...], unified_level: str,
                rows: tuple[str, ...] = DEFAULT_ROWS) -> list[SuiteCell]:
    """The plan. ``rows``: the checkpoint folders ({variant} in the pattern) of the object-specific and
    unified tables; a folder other than a variant name (e.g. ``afforddp_centric``) is a row of its own, run
    as the variant its checkpoint was trained as."""
    from afford_studio.eval.stats import LEVELS

    cells = []
    if "object_specific" in tables:
        for t in tasks:
            for v in rows:
                for lv in LEVELS:
                    cells.append(SuiteCell("object_specific", t, v, v, "object", "seen_instance", lv))
    if "unified" in tables:
        for t in tasks:
            for v in rows:
                for s in SPLITS:
                    cells.append(SuiteCell("unified", t, v, v, "unified", s, unified_level))
    if "ablation" in tables:
        # "+ trajectory" is the AffordDP network with guidance off: it is looked up in the afforddp folder
        for v, net in (("contact", "contact"), ("contact_traj", "afforddp"), ("afforddp", "afforddp")):
            for s in SPLITS:
                cells.append(SuiteCell("ablation", ABLATION_TASK, v, net, "unified", s, unified_level))
    return cells


def _row_variant(c: SuiteCell, ckpt: str) -> str:
    """The variant a cell runs: its row's name when that is a variant, else its checkpoint's variant."""
    from afford_studio.policy.checkpoint import resolve_weights
    from afford_studio.policy.config import VARIANTS

    if c.variant in VARIANTS:
        return c.variant
    return resolve_weights(Path(ckpt))[1].variant


def _find_checkpoint(pattern: str, root: str, c: SuiteCell) -> str | None:
    names = sharing_network(c.network)  # an afforddp folder serves contact_traj and the other way round
    from afford_studio.policy.checkpoint import CheckpointError, resolve_weights

    for net in names:
        p = pattern.format(root=root, setting=c.setting, task=c.task, variant=net)
        if not Path(p).exists():
            continue
        try:  # a run folder whose training has not written a policy yet is not a checkpoint
            resolve_weights(Path(p))
        except (CheckpointError, ValueError, OSError):
            continue
        return p
    return None


def _resume_state(json_path: Path, resume: bool) -> tuple[dict[str, dict], dict[tuple, list]]:
    """The finished cells of an earlier run (``resume``; cells whose every episode crashed, e.g. a checkpoint that
    vanished, are run again) and the results cache keyed (checkpoint, guidance, spec tuple): the ablation's
    "+ guidance" row is the AffordDP cell, also when that cell was finished by an earlier call."""
    from afford_studio.eval.checks import load_suite_json
    from afford_studio.eval.episode import EpisodeResult

    done: dict[str, dict] = {}
    if resume and json_path.is_file():
        old = load_suite_json(json_path)  # bounded, checked (a FIFO, garbage: one line, exit 2)
        done = {c["id"]: c for c in old.get("cells", [])
                if not c.get("skipped") and c.get("rate", {}).get("errors", 0) < max(1, c.get("rate", {}).get("n", 0))}
    cache: dict[tuple, list] = {}
    for d in done.values():
        eps = [EpisodeResult.from_dict(e) for e in d.get("episodes", [])]
        if eps and d.get("checkpoint"):
            cache[(d["checkpoint"], d.get("guidance"), tuple(e.spec for e in eps))] = eps
    return done, cache


@dataclasses.dataclass
class _SuiteRun:
    """What every cell of one ``eval_suite`` call shares: where checkpoints and memories are, how episodes run,
    and the results cache."""

    checkpoints: str
    pattern: str
    memory: Optional[str]
    affordance: str
    episodes: int
    seed: int
    seed_set: Optional[str]
    max_steps: int
    posture: str
    workers: int
    backend: str
    address: Optional[str]
    render: str
    progress: bool
    object_category: Optional[str]
    cache: dict

    def locate(self, c: SuiteCell):
        """(checkpoint, memory, variant, affordance source, why it is skipped or "") of a cell."""
        ckpt = _find_checkpoint(self.pattern, self.checkpoints, c)
        mem = (self.memory.format(root=self.checkpoints, setting=c.setting, task=c.task, variant=c.network)
               if self.memory else None)
        if ckpt is None:
            p = self.pattern.format(root=self.checkpoints, setting=c.setting, task=c.task, variant=c.network)
            return None, mem, None, None, f"no checkpoint at {p}"
        variant = _row_variant(c, ckpt)
        aff = self.affordance if uses_affordance(variant) else "none"
        if aff == "transfer" and (mem is None or not Path(mem).exists()):
            return ckpt, mem, variant, aff, f"no affordance memory at {mem}"
        return ckpt, mem, variant, aff, ""

    def cell(self, c: SuiteCell, cid: str, ckpt: str, mem: Optional[str], variant: str, aff: str) -> dict:
        """Run (or take from the cache) one cell's episodes; its table cell with the paper's number."""
        from afford_studio.eval.episode import RunOptions
        from afford_studio.eval.runner import make_specs, run_episodes
        from afford_studio.eval.tables import make_cell, rate_of

        uses_aff = uses_affordance(variant)
        objects = None
        if c.table == "object_specific":  # trained and evaluated on one object
            ents = task_splits(c.task, "seen_instance")
            e0 = next((e for e in ents if self.object_category is None or e.category == self.object_category), ents[0])
            objects = [(e0.category, int(e0.seed))]
        specs = make_specs(c.task, c.split, c.level, self.episodes, seed=self.seed, affordance=aff,
                           max_steps=self.max_steps, objects=objects,
                           seed_set=self.seed_set if c.table != "object_specific" else None)
        src = resolve_source("checkpoint", ckpt, variant, "default", posture=self.posture)
        key = (ckpt, src.guidance, tuple(specs))
        t0 = time.perf_counter()
        if key in self.cache:
            results = self.cache[key]
        else:
            results = run_episodes(specs, src, RunOptions(memory=mem if uses_aff else None, keep_trace=False,
                                                          render=self.render),
                                   workers=self.workers, backend=self.backend, address=self.address,
                                   progress=self.progress, desc=cid)
            self.cache[key] = results
        cell = make_cell(c.table, c.task, variant, c.split, c.level, rate_of(results), checkpoint=ckpt,
                         guidance=src.guidance, affordance=aff, memory=mem if uses_aff else None, row=c.variant,
                         seed_set=self.seed_set, seed=self.seed)
        cell.update(id=cid, elapsed_s=time.perf_counter() - t0, episodes=[r.to_dict() for r in results])
        if self.posture != "off":
            cell["posture"] = self.posture
        return cell


def eval_suite(
    checkpoints: str = "runs",
    out: str = "eval_suite",
    episodes: int = 30,
    tables: tuple[Literal["object_specific", "unified", "ablation"], ...] = ("object_specific", "unified", "ablation"),
    tasks: tuple[str, ...] = PAPER_TASKS,
    pattern: str = "{root}/{setting}/{task}/{variant}",
    memory: Optional[str] = "{root}/{setting}/{task}/memory",
    affordance: AffordanceChoice = "transfer",
    unified_level: Literal["easy", "median", "hard", "none"] = "easy",
    object_category: Optional[str] = None,
    seed: Optional[int] = None,
    set: Optional[Literal["dev", "test"]] = None,
    rows: tuple[str, ...] = DEFAULT_ROWS,
    posture: PostureMode = "off",
    workers: int = 1,
    backend: Backend = "process",
    address: Optional[str] = None,
    max_steps: int = 0,
    resume: bool = True,
    dry_run: bool = False,
    render: Literal["auto", "on", "off"] = "auto",
    progress: bool = True,
) -> dict:
    """The paper's tables: object-specific (Easy/Median/Hard), unified (seen/unseen instance/unseen category)
    and the OpenDoor ablation (contact only; + trajectory; + guidance), AffordDP vs DP3, ours next to the paper's.

    Checkpoints are found with ``pattern`` (fields root, setting = object|unified, task, variant); the
    "+ trajectory" row uses the AffordDP network with guidance off (no separate training), "+ guidance" is the
    AffordDP row itself (same episodes, run once). Cells without a checkpoint are listed as not run. Results
    go to ``OUT/suite.json`` (cells + per-episode results, rewritten after every cell; ``--resume`` skips cells
    already there) and ``OUT/suite.md``.

    Args:
        checkpoints: root folder of the checkpoints ({root} in the patterns).
        out: output folder.
        episodes: episodes per cell.
        tables: which tables to run.
        tasks: tasks of the object-specific and unified tables (default: the paper's; any registered task).
        pattern: checkpoint folder pattern.
        memory: affordance memory folder pattern (same fields; for --affordance transfer).
        affordance: transfer (from the memory), gt (ground truth) or none.
        unified_level: noise level of the unified and ablation tables.
        object_category: object-specific tables evaluate on this category's first seen instance
            (default: the split's first object).
        seed: seed of episode 0 of every cell (all cells see the same noise draws; default 500000 or the
            --set's base).
        set: the closed-loop seed protocol: dev (tune here) or test (report here, never tune): noise seeds from
            600000 / 700000 and, on the unseen splits, 15 new instances of that set from the generators.
        rows: checkpoint folders of the object-specific and unified tables, one row each (default dp3
            afforddp; add e.g. afforddp_centric for a second AffordDP layout trained into that folder).
        posture: arc = TCP-space rows grasp with the arm posture chosen from the transferred affordance
            (``eval --posture``); recorded in each cell. Cells are identified without it: use another --out.
        workers: parallel workers.
        backend: process, ray or serial.
        address: Ray cluster address.
        max_steps: control-step limit (0 = task default).
        resume: skip cells already in OUT/suite.json.
        dry_run: list the cells and their checkpoints, run nothing.
        render: camera rendering (off: physics only, empty point clouds; plumbing checks only).
        progress: progress bars.
    """
    from afford_studio.eval.commands import eval_seed
    from afford_studio.eval.tables import suite_markdown

    seed = eval_seed(seed, set)
    from afford_studio.eval.checks import check_counts, check_suite_inputs, load_suite_json

    # every count, pattern, checkpoint and memory of the whole plan, before anything is written or run
    check_counts(episodes, workers, max_steps, seed=seed)
    if not dry_run and not Path(checkpoints).is_dir():  # every cell "no checkpoint": a report of nothing
        from afford_studio.errors import UsageError

        raise UsageError("--checkpoints", f"{checkpoints} " + ("is not a folder" if Path(checkpoints).exists()
                                                                else "does not exist") + " (--dry-run lists the "
                                                                "checkpoints a suite would need)")
    check_suite_inputs(suite_cells(tuple(tables), tuple(tasks), unified_level, tuple(rows)), checkpoints, pattern,
                       memory, affordance, out, resume, _find_checkpoint, _row_variant, resolve_source)
    outdir = Path(out)
    outdir.mkdir(parents=True, exist_ok=True)
    json_path, md_path = outdir / "suite.json", outdir / "suite.md"
    done, cache = _resume_state(json_path, resume)
    run = _SuiteRun(checkpoints, pattern, memory, affordance, episodes, seed, set, max_steps, posture, workers, backend,
                    address, render, progress, object_category, cache)
    cells_out: list[dict] = []
    plan = suite_cells(tuple(tables), tuple(tasks), unified_level, tuple(rows))
    t_suite = time.perf_counter()
    for c in plan:
        cid = f"{c.table}/{c.task}/{c.variant}/{c.split}/{c.level}"
        ckpt, mem, variant, aff, skip = run.locate(c)
        if skip:
            cells_out.append(dict(id=cid, **dataclasses.asdict(c), skipped=skip, rate={"successes": 0, "n": 0}))
            print(f"[suite] {cid}: {skip}; skipped")
            continue
        if dry_run:
            print(f"[suite] {cid}: {ckpt} memory={mem if uses_affordance(variant) else '-'}")
            continue
        if cid in done:
            cells_out.append(done[cid])
            print(f"[suite] {cid}: already done ({done[cid]['rate']['successes']}/{done[cid]['rate']['n']})")
            continue
        cell = run.cell(c, cid, ckpt, mem, variant, aff)
        cells_out.append(cell)
        r = cell["rate"]
        print(f"[suite] {cid}: {Rate(r['successes'], r['n'], r['errors']).fmt()}  (paper {cell['paper']})")
        atomic_write_json(json_path, {"cells": cells_out + _kept(done, cells_out)})
    # finished cells of tables outside this call's plan stay in the report (a later --tables unified run
    # must not drop the object-specific table measured before it)
    all_cells = cells_out + _kept(done, cells_out)
    md = suite_markdown(all_cells, rows=tuple(rows))
    report = {"cells": all_cells, "elapsed_s": time.perf_counter() - t_suite,
              "args": dict(checkpoints=checkpoints, episodes=episodes, tables=list(tables), tasks=list(tasks), pattern=pattern,
                           memory=memory, affordance=affordance, unified_level=unified_level, seed=seed, set=set,
                           rows=list(rows), posture=posture)}
    if not dry_run:
        atomic_write_json(json_path, report)
        atomic_write_text(md_path, md)
        print(md)
        print(f"wrote {json_path} and {md_path}")
        if all(c.get("skipped") for c in all_cells):  # no cell had a checkpoint: the run measured nothing
            print(f"eval-suite: none of the {len(all_cells)} cells had a checkpoint under {checkpoints}; "
                  "nothing was evaluated", file=sys.stderr)
            raise SystemExit(1)
    return report


def _kept(done: dict[str, dict], cells: list[dict]) -> list[dict]:
    """Finished cells of an earlier run that this run did not produce again."""
    ids = {c["id"] for c in cells}
    return [d for k, d in done.items() if k not in ids]
