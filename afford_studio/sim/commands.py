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
    if not out.is_dir() or not any(out.iterdir()) or is_scene_folder(out):
        return
    if overwrite:  # the user's consent covers loose files, never a whole dataset, memory, run or working folder
        import os

        from afford_studio.affordance.memory import is_memory_folder
        from afford_studio.data.replay import is_store

        real = os.path.realpath(out)
        here = os.path.realpath(os.getcwd())
        kind = ("a replay store" if is_store(out) else "an affordance memory" if is_memory_folder(out)
                else "a training run" if any((out / n).exists() for n in ("latest.json", "policy.safetensors"))
                else "the current folder or one above it" if os.path.commonpath([here, real]) == real
                else "the home folder" if real == os.path.realpath(os.path.expanduser("~")) else None)
        if kind is None:
            return
        raise UsageError(out, f"--out is {kind}; --overwrite replaces a folder of loose files, never this "
                              "(choose another --out)")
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
    from afford_studio.errors import UsageError

    for opt, v in (("--seed", seed), ("--noise-seed", noise_seed)):
        if not 0 <= v < 1 << 63:  # numpy's generators take no negative seed
            raise UsageError(opt, f"must be an integer in [0, 2^63), got {v}")
    check_scene_output(out, overwrite)
    from afford_studio.sim.capture import capture_scene

    res = capture_scene(task, category, seed, out, level=level, noise_seed=noise_seed)
    n_obj = int((res.scene.mask > 0).sum()) if res.scene.mask is not None else 0
    print(f"wrote {res.folder} ({res.scene.width}x{res.scene.height}, object pixels {n_obj})")
    print(f"preview {res.preview}")
    print(f"contact point (world) {res.contact.round(4).tolist()}")
