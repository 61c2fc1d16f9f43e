"""``afford-studio objects``: the catalog's task splits and categories."""

from __future__ import annotations

import json as _json
from typing import Literal

import tyro


def objects(
    action: tyro.conf.Positional[Literal["list", "categories"]] = "list",
    task: str | None = None,
    split: str = "all",
    json: bool = False,
) -> None:
    """List the objects of the task splits (category, seed, split, target part), or the categories.

    Args:
        action: list (task split entries) or categories.
        task: OpenDoor or PullDrawer (default: both).
        split: all, train (= seen_instance), unseen_instance or unseen_category.
        json: print JSON instead of a table.
    """
    from afford_studio.assets.catalog import CATEGORIES
    from afford_studio.assets.splits import TASKS, normalize_task, task_splits

    if action == "categories":
        rows = [{"category": c.name, "kinds": list(c.kinds), "description": c.description} for c in CATEGORIES.values()]
        if json:
            print(_json.dumps(rows, indent=1))
        else:
            for r in rows:
                print(f"{r['category']:16s} {'/'.join(r['kinds']):12s} {r['description']}")
        return
    tasks = [normalize_task(task)] if task else list(TASKS)
    rows = [e.to_dict() for t in tasks for e in task_splits(t, split)]
    if json:
        print(_json.dumps(rows, indent=1))
        return
    print(f"{'task':11s} {'split':16s} {'category':16s} {'seed':>5s}  part")
    for r in rows:
        print(f"{r['task']:11s} {r['split']:16s} {r['category']:16s} {r['seed']:5d}  {r['part']}")
