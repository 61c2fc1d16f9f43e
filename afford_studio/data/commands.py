"""CLI entry points of the data layer: ``afford-studio dataset export`` (``dataset view`` is the eval layer's,
:func:`afford_studio.eval.rerun_log_demos.view`). ``collect`` lives with the collector (``data/collect.py``)."""

from __future__ import annotations

from typing import Annotated, Literal

import tyro


def export(
    src: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="SRC.zarr")],
    out: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="OUT")],
    format: Literal["lerobot", "dp-zarr2"] = "lerobot",
    task_text: str | None = None,
    fps: float | None = None,
    overwrite: bool = False,
) -> None:
    """Export a demonstration store for other tools: LeRobot v3.0 or a zarr format 2 Diffusion Policy / DP3 store.

    ``--format dp-zarr2`` copies a store of either zarr format (older stores are format 3) into format 2;
    stores the collector writes now are format 2 already and open in DP / DP3 as they are.

    Args:
        src: the zarr replay store.
        out: the folder to write (a LeRobot dataset root, or a .zarr store).
        format: lerobot or dp-zarr2.
        task_text: the task description for every episode (default: from each episode's task).
        fps: frames per second to record (default: the store's, else 25, the collector's control rate).
        overwrite: replace an earlier export of the same format at OUT.
    """
    from afford_studio.data.export import CODEBASE_VERSION, export_lerobot, export_zarr2

    # refused inputs are typed errors (ExportError / DatasetError naming the file): the CLI prints one line
    # and exits 2; the checks all run before anything is written
    if format == "lerobot":
        s = export_lerobot(src, out, task_text=task_text, fps=fps, overwrite=overwrite)
        print(f"{s.out}: LeRobot {CODEBASE_VERSION} dataset, {s.episodes} episodes, {s.frames} frames at "
              f"{s.fps:g} fps, {s.data_files} data file(s); features {', '.join(s.features)}")
    else:
        if fps is not None:
            from afford_studio.errors import UsageError

            raise UsageError("--fps", "applies to --format lerobot only (a zarr store keeps the source's fps)")
        s = export_zarr2(src, out, overwrite=overwrite)
        print(f"{s.out}: zarr format 2 replay buffer, {s.episodes} episodes, {s.frames} frames; "
              f"data/{', data/'.join(s.features)}")
