"""CLI entry points of the data layer: ``afford-studio dataset export`` and ``dataset import``
(``dataset view`` is the eval layer's, :func:`afford_studio.eval.rerun_log_demos.view`). ``collect`` lives
with the collector (``data/collect.py``). Refused inputs are one line and exit code 2 (through
:func:`afford_studio.cli.run_command`)."""

from __future__ import annotations

from typing import Annotated, Literal

import tyro


def export(
    src: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="SRC.zarr")],
    out: Annotated[str | None, tyro.conf.Positional, tyro.conf.arg(metavar="OUT")] = None,
    format: Literal["lerobot", "dp-zarr2", "dp3"] = "lerobot",
    print_config: bool = False,
    name: str | None = None,
    task_text: str | None = None,
    fps: float | None = None,
    overwrite: bool = False,
) -> None:
    """Export a demonstration store for other tools: LeRobot v3.0, or a zarr format 2 Diffusion Policy / DP3
    store (with DP3's task config).

    ``--format dp-zarr2`` copies a store of either zarr format (older stores are format 3) into format 2;
    stores the collector writes now are format 2 already and open in DP / DP3 as they are. ``--format dp3``
    does the same and writes, next to OUT, the DP3 task YAML (OUT without .zarr, plus .yaml) whose
    shape_meta and dataset fields are read from the store. ``--print-config`` prints that YAML for SRC
    itself and writes nothing (SRC must be zarr format 2).

    Args:
        src: the zarr replay store.
        out: the folder to write (a LeRobot dataset root, or a .zarr store); not with --print-config.
        format: lerobot, dp-zarr2 or dp3.
        print_config: print DP3's task config for SRC (shape_meta, dataset) instead of exporting.
        name: the DP3 task name (default: the store's file name without .zarr).
        task_text: the task description for every episode (default: from each episode's task).
        fps: frames per second to record (default: the store's, else 25, the collector's control rate).
        overwrite: replace an earlier export of the same format at OUT.
    """
    from afford_studio.cli import run_command

    run_command("dataset export", lambda: _export(src, out, format, print_config, name, task_text, fps, overwrite))


def _export(src, out, format, print_config, name, task_text, fps, overwrite) -> None:
    from pathlib import Path

    from afford_studio.data import dp3_config
    from afford_studio.data.export import CODEBASE_VERSION, export_lerobot, export_zarr2
    from afford_studio.errors import UsageError

    if print_config:
        if out is not None:
            raise UsageError("--print-config", "prints the config of SRC and writes nothing; leave out OUT "
                                               "(or use --format dp3 OUT to export and write the config)")
        print(dp3_config.config_yaml(dp3_config.dp3_task_config(src, name=name)), end="")
        return
    if out is None:
        raise UsageError("OUT", "missing: the folder to export to (or --print-config to print DP3's config)")
    if format == "lerobot":
        s = export_lerobot(src, out, task_text=task_text, fps=fps, overwrite=overwrite)
        print(f"{s.out}: LeRobot {CODEBASE_VERSION} dataset, {s.episodes} episodes, {s.frames} frames at "
              f"{s.fps:g} fps, {s.data_files} data file(s); features {', '.join(s.features)}")
        return
    if fps is not None:
        raise UsageError("--fps", "applies to --format lerobot only (a zarr store keeps the source's fps)")
    yaml_path = None
    if format == "dp3":
        from afford_studio.data.layout import inspect_store

        inspect_store(src, need=("state", "action", "point_cloud"))  # refuse before anything is written
        o = Path(out)
        yaml_path = o.with_name(o.name.removesuffix(".zarr") + ".yaml")
        dp3_config.check_config_target(yaml_path, overwrite)
    s = export_zarr2(src, out, overwrite=overwrite)
    print(f"{s.out}: zarr format 2 replay buffer, {s.episodes} episodes, {s.frames} frames; "
          f"data/{', data/'.join(s.features)}")
    if yaml_path is not None:
        cfg = dp3_config.dp3_task_config(s.out, name=name)
        dp3_config.write_config(cfg, yaml_path, overwrite=overwrite)
        meta = cfg["shape_meta"]
        print(f"{yaml_path}: DP3 task config {cfg['name']!r}: point_cloud {meta['obs']['point_cloud']['shape']}, "
              f"agent_pos {meta['obs']['agent_pos']['shape']}, action {meta['action']['shape']}")


def import_(
    src: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="SRC")],
    out: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="OUT.zarr")],
    map: Annotated[tuple[str, ...], tyro.conf.UseAppendAction] = (),
    overwrite: bool = False,
) -> None:
    """Import a LeRobot v3.0 dataset or a Diffusion Policy / DP3 zarr store into our store layout.

    The result trains (``train --data OUT.zarr``), views and exports like a collected store. Keys are
    mapped ``TARGET=SOURCE``: ``--map state=observation.state --map action=action --map
    point_cloud=observation.point_cloud`` (defaults: LeRobot's names for our export, the same key for
    zarr); targets state and action are required, point_cloud, contact and trajectory optional. A shape
    that does not fit its target is refused with one line.

    Args:
        src: a LeRobot v3.0 dataset folder (meta/info.json + parquet) or a zarr replay store.
        out: the zarr store to write (format 2).
        map: TARGET=SOURCE, repeatable: state, action, point_cloud, contact, trajectory.
        overwrite: replace an earlier import at OUT.
    """
    from afford_studio.cli import run_command

    def run():
        from afford_studio.data.importer import import_dataset

        s = import_dataset(src, out, maps=list(map), overwrite=overwrite)
        shapes = ", ".join(f"{t} {list(v)} <- {s.mapping[t]}" for t, v in s.shapes.items())
        print(f"{s.out}: {s.episodes} episodes, {s.frames} frames from {s.source_kind} {src} "
              f"({'an afford-studio store' if s.ours else 'a replay buffer'}); {shapes}")

    run_command("dataset import", run)
