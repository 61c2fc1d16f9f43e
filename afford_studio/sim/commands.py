"""CLI commands of the sim layer."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from afford_studio.assets.splits import TASKS


def check_scene_output(out: Path, overwrite: bool = False) -> None:
    """Refuse to replace ``out`` when that would delete something the project did not write (``UsageError``)."""
    from afford_studio.errors import UsageError
    from afford_studio.perception.rgbd import is_scene_folder

    out = Path(out)
    if out.is_symlink() or (out.exists() and not out.is_dir()):
        raise UsageError(out, "--out exists and is not a folder")
    if overwrite or not out.is_dir() or not any(out.iterdir()) or is_scene_folder(out):
        return
    raise UsageError(out, "--out is a non-empty folder that is not a scene folder (it holds files other than "
                          "color/depth/mask/camera/meta/preview); choose another --out or pass --overwrite")


def render(category: str = "cabinet", seed: int = 0, out: Path = Path("workspace/scenes/demo"),
           task: Literal[TASKS] | None = None,
           level: Literal["easy", "median", "hard"] = "easy", noise_seed: int = 0, overwrite: bool = False) -> None:
    """Render an RGB-D scene folder (color/depth/camera/mask + preview.png) of the Panda before an object.

    Args:
        category: catalog category (see `afford-studio objects list`).
        seed: instance seed; any integer gives a reproducible instance.
        out: scene folder to write (replaced atomically). An existing non-empty folder must be a scene folder
            holding only scene files, unless --overwrite.
        task: which task's target part to annotate; default from the category.
        level: noise level of the object and robot placement.
        noise_seed: seed of the placement noise.
        overwrite: replace --out even when it holds other files (they are deleted).
    """
    check_scene_output(out, overwrite)
    from afford_studio.sim.capture import capture_scene

    res = capture_scene(task, category, seed, out, level=level, noise_seed=noise_seed)
    n_obj = int((res.scene.mask > 0).sum()) if res.scene.mask is not None else 0
    print(f"wrote {res.folder} ({res.scene.width}x{res.scene.height}, object pixels {n_obj})")
    print(f"preview {res.preview}")
    print(f"contact point (world) {res.contact.round(4).tolist()}")
