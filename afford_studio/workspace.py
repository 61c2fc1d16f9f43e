"""The studio's embedded default workspace: a demo memory, a demo scene, policy checkpoints and a small
demonstration store, built by the project's own code on first run (``afford-studio prepare``; ``serve`` calls
it when anything is missing)."""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass, field
from pathlib import Path

from afford_studio._vulkan import PROJECT_ROOT
from afford_studio.assets.splits import TASKS

DEFAULT_WORKSPACE = PROJECT_ROOT / "workspace"
SHIPPED_CHECKPOINTS = PROJECT_ROOT / "checkpoints"  # small cpu-preset checkpoints committed to the repo
DEMO_STORE = Path("demos") / "opendoor.zarr"  # the Demos tab's store on a fresh workspace
DEMO_EPISODES = 3


@dataclass
class Workspace:
    """Folders of a studio workspace and what the demo put in them."""

    root: Path
    demo_scene: Path | None = None
    demo_store: Path | None = None
    memory_entries: int = 0
    checkpoints: dict[str, Path] = field(default_factory=dict)

    @property
    def scenes(self) -> Path:
        return self.root / "scenes"

    @property
    def memory(self) -> Path:
        return self.root / "memory"

    @property
    def checkpoints_dir(self) -> Path:
        return self.root / "checkpoints"


SHIPPED_NAMES = ("policy.json", "policy.safetensors", "loss.png", "routes.json")
"""The file names a shipped checkpoint folder (and each member folder of a routed one) is made of."""


def _files(d: Path) -> set[str]:
    """Relative paths of the regular files under ``d``."""
    return {str(p.relative_to(d)) for p in d.rglob("*") if p.is_file() and not p.is_symlink()}


def _stale_copy(src: Path, dst: Path) -> bool:
    """Whether ``dst`` looks like a copy an older ``prepare`` made of a previous shipped checkpoint: a file of the
    shipped tree (``policy.json``, weights, a routed checkpoint's ``routes.json`` and member folders) differs
    from the shipped one, and ``dst`` holds only shipped file names in the shipped folders (a training run has
    checkpoints/, latest.json, ...), so the new release may replace it. A copy edited in place under the same
    names is replaced too."""
    if not all((d / "policy.json").is_file() for d in (src, dst)):
        return False
    if any(p.is_symlink() for p in dst.rglob("*")):
        return False  # a link anywhere: not a copy prepare made
    shipped, have = _files(src), _files(dst)
    if all(_same_bytes(src / n, dst / n) for n in shipped | have):
        return False
    folders = {str(Path(n).parent) for n in shipped}
    if any(str(p.relative_to(dst)) not in folders for p in dst.rglob("*") if p.is_dir()):
        return False  # a folder the release does not have (a training run's checkpoints/, ...)
    return all(str(Path(n).parent) in folders and Path(n).name in SHIPPED_NAMES for n in have)


def _same_bytes(a: Path, b: Path) -> bool:
    """Both files absent, or both present with equal contents."""
    if not (a.is_file() and b.is_file()):
        return a.is_file() == b.is_file()
    return a.stat().st_size == b.stat().st_size and a.read_bytes() == b.read_bytes()


def committed_episodes(store: Path) -> int:
    """Committed episodes of a replay store (0 when it is missing or unreadable)."""
    try:
        from afford_studio.data.layout import inspect_store

        return inspect_store(store).n_episodes
    except Exception:
        return 0


def prepare_demo_store(root: Path, episodes: int = DEMO_EPISODES, progress: bool = True) -> Path:
    """``W/demos/opendoor.zarr``: a few scripted-expert OpenDoor demonstrations of training objects, so the
    studio's Demos tab (and its predictions view) has something to open on a fresh workspace. The clouds are
    recorded as the workspace's OpenDoor policy observes (its points per cloud and camera), so that policy runs
    on them; without a checkpoint, the collector's defaults. A store already holding ``episodes`` episodes is
    kept as it is (nothing renders); an interrupted one is resumed by the collector."""
    from afford_studio.data.collect import collect_demos

    out = Path(root) / DEMO_STORE
    if committed_episodes(out) >= episodes:
        return out
    n_points, (w, h) = 1024, (320, 240)
    ckpt = Path(root) / "checkpoints" / "OpenDoor"
    if (ckpt / "policy.json").is_file():
        from afford_studio.eval.controllers import checkpoint_obs_resolution
        from afford_studio.policy.checkpoint import resolve_weights

        cfg = resolve_weights(ckpt)[1]
        n_points, (w, h) = int(cfg.input_points), checkpoint_obs_resolution(cfg)
    out.parent.mkdir(parents=True, exist_ok=True)
    collect_demos("OpenDoor", "train", episodes, "easy", str(out), n_points=n_points, obs_width=w, obs_height=h,
                  progress=progress)
    return out


def prepare_workspace(root: Path = DEFAULT_WORKSPACE, progress: bool = True, demo_episodes: int = DEMO_EPISODES) -> Workspace:
    """Create (idempotently) the demo memory, a demo scene of an unseen object, and the checkpoints.

    The memory holds render entries of every object the shipped policies were trained on: each task's 5
    training objects and the extended protocol's added ones (``extra_train``: OpenDoor's flap cabinets), so a
    drop-down door can retrieve a drop-down source; an older workspace gains the entries it lacks."""
    from afford_studio.assets.splits import EXTRA_TRAIN, task_splits
    from afford_studio.sim.capture import capture_scene

    ws = Workspace(root=Path(root))
    for d in (ws.scenes, ws.memory, ws.checkpoints_dir):
        d.mkdir(parents=True, exist_ok=True)
    from afford_studio.affordance.commands import build_render_memory

    build_render_memory(ws.memory, progress=progress)
    ws.memory_entries = build_render_memory(ws.memory, split=EXTRA_TRAIN, progress=progress)
    entry = task_splits("OpenDoor", "unseen_instance")[0]
    demo = ws.scenes / f"demo_OpenDoor_{entry.category}_{entry.seed}"
    if not (demo / "camera.json").exists():
        capture_scene("OpenDoor", entry.category, entry.seed, demo, level="easy", noise_seed=1, part=entry.part)
    ws.demo_scene = demo
    for task in TASKS:
        dst = ws.checkpoints_dir / task
        src = SHIPPED_CHECKPOINTS / task
        if src.is_dir() and (not dst.exists() or _stale_copy(src, dst)):
            tmp = dst.with_name(f".{task}.tmp")
            shutil.rmtree(tmp, ignore_errors=True)
            shutil.copytree(src, tmp)
            if dst.exists():  # an older shipped copy: the new one replaces it whole
                shutil.rmtree(dst)
            tmp.rename(dst)
        if dst.is_dir():
            ws.checkpoints[task] = dst
    if demo_episodes > 0:  # after the checkpoints: the demos are recorded as the OpenDoor policy observes
        ws.demo_store = prepare_demo_store(ws.root, demo_episodes, progress=progress)
    (ws.root / "workspace.json").write_text(json.dumps({"demo_scene": str(ws.demo_scene), "memory_entries": ws.memory_entries,
                                                        "demo_store": str(ws.demo_store) if ws.demo_store else None,
                                                        "checkpoints": {k: str(v) for k, v in ws.checkpoints.items()}}, indent=1))
    return ws


def prepare(workspace: Path = DEFAULT_WORKSPACE) -> None:
    """Build the studio's demo workspace: memory from the training objects, a demo scene, checkpoints and a
    small demonstration store (demos/opendoor.zarr, 3 scripted-expert episodes) for the Demos tab.

    Args:
        workspace: folder to fill (idempotent: what exists is kept).
    """
    ws = prepare_workspace(workspace)
    print(f"workspace {ws.root}: {ws.memory_entries} memory entries, demo scene {ws.demo_scene}, "
          f"checkpoints {sorted(ws.checkpoints) or 'none'}, demonstrations {ws.demo_store}")
