"""``afford-studio objects``: the catalog's task splits and categories."""

from __future__ import annotations

import json as _json
from typing import Literal

import tyro


def objects(
    action: tyro.conf.Positional[Literal["list", "categories", "families", "screenshots"]] = "list",
    task: str | None = None,
    split: str = "all",
    json: bool = False,
    out: str = "docs/images/catalog",
    seed: int = 0,
    category: tuple[str, ...] = (),
) -> None:
    """List the objects of the task splits (category, seed, split, target part), the categories, the
    object families (held out as a whole by a leave-one-family-out protocol), or render one instance of
    every category in front of the robot (screenshots).

    Args:
        action: list (task split entries), categories, families, or screenshots.
        task: a registered task (OpenDoor, PullDrawer, ...; default: every task).
        split: all, train (= seen_instance), unseen_instance, unseen_category, extra_train (the extended
            protocol's added training objects), scaled_train (the scaled protocol's) or family_train (the
            families protocol's family instances); none of these is part of all.
        json: print JSON instead of a table.
        out: folder for the screenshots (one PNG per category).
        seed: object seed of the screenshots.
        category: screenshots of these categories only (default: every category).
    """
    if action == "screenshots":
        from afford_studio.assets.catalog import CATEGORIES
        from afford_studio.errors import UsageError

        unknown = [c for c in category if c not in CATEGORIES]
        if unknown:
            raise UsageError("--category", f"unknown category {unknown[0]!r}; choose from {', '.join(CATEGORIES)}")
        for path in catalog_screenshots(out, seed, categories=list(category) or None):
            print(path)
        return
    from afford_studio.assets.catalog import CATEGORIES
    from afford_studio.assets.splits import TASKS, normalize_task as _normalize_task, task_splits
    from afford_studio.errors import UsageError

    def normalize_task(t: str) -> str:
        try:
            return _normalize_task(t)
        except UsageError:  # already names --task
            raise
        except ValueError as exc:
            raise UsageError("--task", str(exc)) from None

    if action == "categories":
        rows = [{"category": c.name, "kinds": list(c.kinds), "description": c.description} for c in CATEGORIES.values()]
        if json:
            print(_json.dumps(rows, indent=1))
        else:
            for r in rows:
                print(f"{r['category']:16s} {'/'.join(r['kinds']):12s} {r['description']}")
        return
    if action == "families":
        from afford_studio.assets.families import FAMILIES, family_names

        names = family_names(normalize_task(task)) if task else list(FAMILIES)
        rows = [{"family": n, "categories": list(FAMILIES[n].categories), "tasks": list(FAMILIES[n].tasks)}
                for n in names]
        if json:
            print(_json.dumps(rows, indent=1))
        else:
            for r in rows:
                print(f"{r['family']:24s} {'/'.join(r['tasks']):20s} {', '.join(r['categories'])}")
        return
    tasks = [normalize_task(task)] if task else list(TASKS)
    rows = [e.to_dict() for t in tasks for e in task_splits(t, split)]
    if json:
        print(_json.dumps(rows, indent=1))
        return
    print(f"{'task':11s} {'split':16s} {'category':16s} {'seed':>5s}  part")
    for r in rows:
        print(f"{r['task']:11s} {r['split']:16s} {r['category']:16s} {r['seed']:5d}  {r['part']}")


def catalog_screenshots(out: str = "docs/images/catalog", seed: int = 0, width: int = 800, height: int = 600,
                        categories: list[str] | None = None) -> list[str]:
    """One PNG per category (every category, or those in ``categories``): the object (seed ``seed``, default
    part marked) placed in front of the Panda."""
    from pathlib import Path

    from PIL import Image, ImageDraw

    from afford_studio.assets.catalog import CATEGORIES
    from afford_studio.sim.scene import CameraConfig, SimConfig
    from afford_studio.sim.tasks import build_demo_scene

    Path(out).mkdir(parents=True, exist_ok=True)
    paths = []
    for name in categories or list(CATEGORIES):
        sim, env = build_demo_scene(name, seed, sim_config=SimConfig(render="on", camera=CameraConfig(width=width, height=height)))
        c = env.gt_contact()
        (x0, y0, z0), (x1, y1, z1) = env.asset.bounds
        top = z1 + env.asset.stand_height
        sim.set_camera_pose((0.05, -1.0, max(1.15, top + 0.4)), (0.7, 0.0, 0.45 * top))
        sc = sim.capture("object")
        img = Image.fromarray(sc.color)
        d = ImageDraw.Draw(img)
        u, v = sc.world_to_pixel(c)
        d.ellipse([u - 6, v - 6, u + 6, v + 6], outline=(255, 40, 40), width=3)
        traj = sc.world_to_pixel(env.gt_trajectory())
        d.line([tuple(p) for p in traj], fill=(40, 200, 255), width=3)
        d.text((10, 10), f"{name}-{seed}  part {env.entry.part}  ({env.part_ann.handle_type}, {env.part_ann.handle_orientation})",
               fill=(0, 0, 0))
        p = str(Path(out) / f"{name}.png")
        img.save(p)
        paths.append(p)
        env.close()
    return paths
