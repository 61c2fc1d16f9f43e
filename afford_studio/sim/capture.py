"""Capture an RGB-D scene folder of the Panda in front of a catalog object: the one call that the
``render`` command, the studio's scene panel and the benchmarks share."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from afford_studio.perception.rgbd import RGBDScene, save_scene
from afford_studio.tasks import get_task


@dataclass
class CaptureResult:
    """A captured scene, where it was written, and the ground-truth affordance of the target part."""

    scene: RGBDScene
    folder: Path
    preview: Path
    contact: np.ndarray  # (3,) world, ground truth
    trajectory: np.ndarray  # (8, 3) world, ground truth


def categories_for_task(task: str) -> list[str]:
    """Catalog categories that have a part of the task's kind (doors for OpenDoor, drawers for PullDrawer)."""
    from afford_studio.assets.catalog import CATEGORIES

    kind = get_task(task).kind
    return [name for name, cat in CATEGORIES.items() if kind in cat.kinds]


def default_task_for(category: str) -> str:
    """The task of a category's first part kind (``afford_studio.assets.splits.default_task``)."""
    from afford_studio.assets.splits import default_task

    return default_task(category)


def capture_scene(task: str | None, category: str, seed: int, out: Path, level: str = "easy",
                  noise_seed: int = 0, part: str | None = None) -> CaptureResult:
    """Render the first frame of a task episode and write it as a scene folder plus ``preview.png``."""
    from afford_studio.sim.tasks import render_task_scene

    task = task or default_task_for(category)
    ts = render_task_scene(task, category, seed, level=level, noise_seed=noise_seed, part=part)
    scene = ts.scene
    scene.meta.setdefault("task", task)
    scene.meta["gt_contact"] = np.asarray(ts.contact).tolist()
    scene.meta["gt_trajectory"] = np.asarray(ts.trajectory).tolist()
    folder = save_scene(scene, Path(out))
    preview = folder / "preview.png"
    preview_image(scene, ts.contact, ts.trajectory).save(preview)
    return CaptureResult(scene=scene, folder=folder, preview=preview, contact=np.asarray(ts.contact),
                         trajectory=np.asarray(ts.trajectory))


def preview_image(scene: RGBDScene, contact=None, trajectory=None) -> Image.Image:
    """The colour image with the object mask outlined, the contact point and trajectory drawn."""
    img = Image.fromarray(scene.color.copy())
    if scene.mask is not None:
        m = scene.mask > 0
        edge = m & ~(np.roll(m, 1, 0) & np.roll(m, -1, 0) & np.roll(m, 1, 1) & np.roll(m, -1, 1))
        arr = np.array(img)
        arr[edge] = (40, 200, 255)
        img = Image.fromarray(arr)
    draw = ImageDraw.Draw(img)
    if trajectory is not None:
        uv = scene.world_to_pixel(np.asarray(trajectory))
        draw.line([tuple(p) for p in uv], fill=(255, 200, 0), width=3)
        for p in uv:
            draw.ellipse([p[0] - 3, p[1] - 3, p[0] + 3, p[1] + 3], fill=(255, 200, 0))
    if contact is not None:
        u, v = scene.world_to_pixel(np.asarray(contact))
        draw.ellipse([u - 6, v - 6, u + 6, v + 6], outline=(255, 0, 0), width=3)
    return img
