"""The DP3 task configuration of a replay store: the ``shape_meta`` and ``dataset`` fields that let DP3's
training script (``train.py --config-name=dp3.yaml task=<name>``) read the store unchanged.

DP3 sizes its networks from ``shape_meta`` (``obs.point_cloud.shape`` [N, C], ``obs.agent_pos.shape``
[state width], ``action.shape`` [action width]); its own task files say [512, 3], [9] and [4] (MetaWorld).
The fields written here are read from the store's arrays, so they always match it. The dataset class is
DP3's ``MetaworldDataset``: it reads exactly ``data/state`` (as ``agent_pos``), ``data/action`` and
``data/point_cloud`` of a zarr format 2 replay buffer, which is our layout. ``env_runner`` is null: DP3's
trainer then skips rollouts and ranks checkpoints by the training loss (there is no simulator of ours in DP3).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from afford_studio.data.layout import StoreLayout, inspect_store
from afford_studio.errors import DatasetError

DP3_DATASET = "diffusion_policy_3d.dataset.metaworld_dataset.MetaworldDataset"
#: first line of every task file written here (an existing file is replaced only when it starts with it)
MARKER = "# DP3 task config written by afford-studio dataset export"


def store_zarr_format(layout: StoreLayout) -> int:
    return int(layout.root.metadata.zarr_format)


def dp3_task_config(src: str | os.PathLike, name: str | None = None, zarr_path: str | os.PathLike | None = None,
                    val_ratio: float = 0.02, seed: int = 42) -> dict[str, Any]:
    """The task config (a dict in DP3's task-YAML layout) for the store ``src``; ``zarr_path`` is what the
    config points DP3 at (default: ``src`` itself, resolved). Refuses a store DP3 cannot read: zarr
    format 3, or no ``data/point_cloud``."""
    layout = inspect_store(src, need=("state", "action", "point_cloud"))
    if store_zarr_format(layout) != 2:
        raise DatasetError(layout.path, "is a zarr format 3 store; DP3's ReplayBuffer reads format 2 only "
                                        "(write a copy with: dataset export SRC OUT.zarr --format dp3)")
    n, c = layout.shapes["point_cloud"][1:]
    name = name or Path(layout.path).name.removesuffix(".zarr")
    return {
        "name": name,
        "task_name": "${name}",
        "shape_meta": {
            "obs": {
                "point_cloud": {"shape": [int(n), int(c)], "type": "point_cloud"},
                "agent_pos": {"shape": [int(layout.shapes["state"][1])], "type": "low_dim"},
            },
            "action": {"shape": [int(layout.shapes["action"][1])]},
        },
        "env_runner": None,
        "dataset": {
            "_target_": DP3_DATASET,
            "zarr_path": str(Path(zarr_path or layout.path).resolve()),
            "horizon": "${horizon}",
            "pad_before": "${eval:'${n_obs_steps}-1'}",
            "pad_after": "${eval:'${n_action_steps}-1'}",
            "seed": int(seed),
            "val_ratio": float(val_ratio),
            "max_train_episodes": None,
        },
    }


def config_yaml(cfg: dict[str, Any]) -> str:
    """The task config as DP3's YAML (``diffusion_policy_3d/config/task/<name>.yaml``), with the policy
    settings it implies as comments."""
    import yaml

    c = cfg["shape_meta"]["obs"]["point_cloud"]["shape"][1]
    notes = [MARKER,
             f"# put it at diffusion_policy_3d/config/task/{cfg['name']}.yaml and train with",
             f"#   python train.py --config-name=dp3.yaml task={cfg['name']}",
             "# (zarr 2.x is needed by DP3's ReplayBuffer; the store is zarr format 2)"]
    if c > 3:
        notes.append(f"# the clouds have {c} channels (xyz + {c - 3}); DP3 uses xyz unless policy.use_pc_color=true "
                     f"and policy.pointcloud_encoder_cfg.in_channels={c}")
    class Dumper(yaml.SafeDumper):  # block mappings, flow lists: DP3's own files write shape: [512, 3]
        pass

    Dumper.add_representer(list, lambda d, v: d.represent_sequence("tag:yaml.org,2002:seq", v, flow_style=True))
    return "\n".join(notes) + "\n" + yaml.dump(cfg, Dumper=Dumper, sort_keys=False, default_flow_style=False)


def check_config_target(path: str | os.PathLike, overwrite: bool) -> None:
    """Refuse to replace anything but an earlier config written here (starts with :data:`MARKER`), and
    that only with ``overwrite``."""
    from afford_studio.errors import UsageError

    p = Path(path)
    if p.is_symlink() or (p.exists() and not p.is_file()):
        raise UsageError(p, "exists and is not a regular file; refusing to replace it")
    if p.exists():
        if not overwrite:
            raise UsageError(p, "exists (pass --overwrite to replace an earlier export)")
        with open(p, "rb") as f:
            head = f.read(len(MARKER) + 1)
        if not head.startswith(MARKER.encode()):
            raise UsageError(p, "exists and is not a task config written by dataset export; refusing to replace it")


def write_config(cfg: dict[str, Any], path: str | os.PathLike, overwrite: bool = False) -> Path:
    """Write the YAML atomically, after :func:`check_config_target`."""
    from afford_studio.io import atomic_write_text

    check_config_target(path, overwrite)
    atomic_write_text(Path(path), config_yaml(cfg))
    return Path(path)
