"""Tables of success rates in the paper's layout, ours next to the paper's, as Markdown.

A *cell* is one evaluated configuration: ``{"table", "task", "variant", "split", "level", "rate": Rate.to_dict(),
"paper": percent or None, ...}``. ``eval`` writes one cell, ``eval-suite`` many; ``suite_markdown`` renders
the object-specific, unified and ablation tables from whatever cells exist (missing ones show as "-").
"""

from __future__ import annotations

from typing import Any, Iterable

from afford_studio.eval.stats import (
    ABLATION_ROWS, ABLATION_TASK, LEVELS, PAPER, SPLITS, TASKS, VARIANT_TO_PAPER, Rate, canonical_task, paper_value,
)

LEVEL_NAMES = {"easy": "Easy", "median": "Median", "hard": "Hard"}
SPLIT_NAMES = {"seen_instance": "Seen instance", "unseen_instance": "Unseen instance", "unseen_category": "Unseen category"}


def rate_of(results: Iterable[Any]) -> Rate:
    """Success rate of ``EpisodeResult``s (or their dicts); crashed episodes count as failures."""
    succ, err = [], []
    for r in results:
        d = r if isinstance(r, dict) else r.__dict__
        succ.append(bool(d.get("success")) and not d.get("error"))
        err.append(bool(d.get("error")))
    return Rate.of(succ, err)


def make_cell(table: str, task: str, variant: str, split: str, level: str, rate: Rate, **extra: Any) -> dict[str, Any]:
    """One table cell with the paper's number for the same configuration (None where the paper has none)."""
    if table == "ablation":
        row = dict(ABLATION_ROWS).get(variant)
        col = SPLITS.index(split) if split in SPLITS else -1
    else:
        row = VARIANT_TO_PAPER.get(variant)
        col = (LEVELS.index(level) if level in LEVELS else -1) if table == "object_specific" else (
            SPLITS.index(split) if split in SPLITS else -1)
    paper = paper_value(table, task, row, col) if (row is not None and col >= 0) else None
    return dict(table=table, task=canonical_task(task), variant=variant, split=split, level=level,
                rate=rate.to_dict(), paper=paper, **extra)


def _fmt_cell(cell: dict | None) -> str:
    if cell is None:
        return "-"
    if cell.get("skipped"):
        return "not run"
    r = cell["rate"]
    return Rate(r["successes"], r["n"], r.get("errors", 0)).fmt()


def _fmt_paper(v: float | None) -> str:
    return "-" if v is None else f"{v:.1f}"


def _find(cells: list[dict], **kw) -> dict | None:
    for c in cells:
        if all(c.get(k) == v for k, v in kw.items()):
            return c
    return None


def _row_of(cell: dict) -> str:
    """A cell's row: the suite's row folder, else its variant (cells written before rows existed)."""
    return cell.get("row") or cell.get("variant")


def _methods_markdown(cells: list[dict], table: str, field: str, columns: tuple[str, ...], names: dict[str, str],
                      rows_: tuple[str, ...] = ("dp3", "afforddp")) -> str:
    """One row per method of one task-by-method table (ours; the paper's below the DP3 and AffordDP rows), one
    column per value of ``field`` ("level" for the object-specific table, "split" for the unified one)."""
    rows = ["| Task | Method | " + " | ".join(names[c] for c in columns) + " |", "|---" * (len(columns) + 2) + "|"]
    # every task the paper has this table for, and any other task with a cell in it
    tasks = [t for t in TASKS if t in PAPER[table] or any(x.get("table") == table and x.get("task") == t for x in cells)]
    for task in tasks:
        for row in rows_:
            name = VARIANT_TO_PAPER.get(row, row)
            ours = [next((x for x in cells if x.get("table") == table and x.get("task") == task and _row_of(x) == row
                          and x.get(field) == c), None) for c in columns]
            rows.append(f"| {task} | {name} (ours) | " + " | ".join(_fmt_cell(c) for c in ours) + " |")
            paper = PAPER[table].get(task, {}).get(name) if row in VARIANT_TO_PAPER else None
            if paper is not None:
                rows.append(f"| {task} | {name} (paper) | " + " | ".join(_fmt_paper(v) for v in paper) + " |")
    return "\n".join(rows)


def object_specific_markdown(cells: list[dict], rows: tuple[str, ...] = ("dp3", "afforddp")) -> str:
    return _methods_markdown(cells, "object_specific", "level", LEVELS, LEVEL_NAMES, rows)


def unified_markdown(cells: list[dict], rows: tuple[str, ...] = ("dp3", "afforddp")) -> str:
    return _methods_markdown(cells, "unified", "split", SPLITS, SPLIT_NAMES, rows)


def ablation_markdown(cells: list[dict], task: str = ABLATION_TASK) -> str:
    rows = [f"| {task}, unified | Seen instance | Unseen instance | Unseen category |", "|---|---|---|---|"]
    for variant, name in ABLATION_ROWS:
        ours = [_find(cells, table="ablation", task=task, variant=variant, split=s) for s in SPLITS]
        rows.append(f"| {name} (ours) | " + " | ".join(_fmt_cell(c) for c in ours) + " |")
        rows.append(f"| {name} (paper) | " + " | ".join(_fmt_paper(v) for v in PAPER["ablation"][name]) + " |")
    return "\n".join(rows)


def suite_markdown(cells: list[dict], title: str = "Closed-loop evaluation", notes: list[str] | None = None,
                   rows: tuple[str, ...] = ("dp3", "afforddp")) -> str:
    """All three tables; each of our cells reads ``rate% [95% Wilson CI] (successes/episodes)``."""
    parts = [f"# {title}", "",
             "Success rate in percent with the 95% Wilson score interval and the episode count; "
             "the paper's numbers (AffordDP, CVPR 2025) below ours. Crashed episodes count as failures.", ""]
    have = {c["table"] for c in cells}
    if "object_specific" in have:
        parts += ["## Object-specific training (noise levels)", "", object_specific_markdown(cells, rows), ""]
    if "unified" in have:
        parts += ["## Unified training (generalization)", "", unified_markdown(cells, rows), ""]
    if "ablation" in have:
        parts += [f"## Ablation ({ABLATION_TASK}, unified)", "", ablation_markdown(cells), ""]
    for c in cells:
        if c.get("skipped"):
            parts.append(f"- not run: {c['table']} {c['task']} {c['variant']} {c['split']} {c['level']}: {c['skipped']}")
    for n in notes or []:
        parts.append(f"- {n}")
    return "\n".join(parts).rstrip() + "\n"


TABLE_NAMES = {"object_specific": "object-specific", "unified": "unified", "ablation": "ablation"}


def single_markdown(cell: dict) -> str:
    """One ``eval`` run as a one-row table; the paper column names the table its number is from."""
    p = cell.get("paper")
    paper = f"Paper ({TABLE_NAMES.get(cell.get('table'), cell.get('table'))})" if cell.get("table") else "Paper"
    return (
        f"| Task | Variant | Split | Level | Success (ours) | {paper} |\n|---|---|---|---|---|---|\n"
        f"| {cell['task']} | {cell['variant']} | {cell['split']} | {cell['level']} | {_fmt_cell(cell)} | {_fmt_paper(p)} |\n"
    )
