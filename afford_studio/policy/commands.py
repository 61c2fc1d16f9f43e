"""CLI entry points of the policy layer (``afford-studio train``, ``route`` and ``bench-policy``)."""

from __future__ import annotations

import json as _json
from pathlib import Path
from typing import Literal

from afford_studio.policy.config import Variant
from afford_studio.policy.layouts import LAYOUT_NAMES

LayoutName = Literal[LAYOUT_NAMES]  # the named layouts (policy/layouts.py)


def train(
    data: Path,
    out: Path,
    variant: Variant = "afforddp",
    preset: Literal["cpu", "paper"] = "cpu",
    recipe: Literal["default", "dp3"] = "default",
    layout: LayoutName = "paper",
    crop_radius: float | None = None,
    steps: int | None = None,
    epochs: int | None = None,
    batch_size: int | None = None,
    n_points: int | None = None,
    lr: float | None = None,
    seed: int | None = None,
    checkpoint_every: int | None = None,
    normalize_affordance: bool | None = None,
    prediction_type: Literal["epsilon", "sample"] | None = None,
    device: str | None = None,
    threads: int | None = None,
    stop_at: int | None = None,
    splits: tuple[str, ...] = (),
    progress: bool = True,
) -> None:
    """Train a policy on a collected zarr dataset; rerunning the same command resumes from the last checkpoint.

    Args:
        data: the collector's zarr replay buffer (data/point_cloud, state, action, contact, trajectory).
        out: run directory (checkpoints/, policy.safetensors, loss.png); an existing run there is resumed.
        variant: afforddp (contact + trajectory, guided at inference), contact_traj, contact, or dp3.
        preset: cpu (small, minutes on 2 cores) or paper (the paper's sizes; needs a GPU).
        recipe: default, or dp3: DP3's diffusion recipe (100 train timesteps, sample prediction, point clouds
            normalized to [-1, 1]) on the preset's sizes; with --variant dp3 the faithful DP3 baseline.
        layout: a named layout (afford_studio/policy/layouts.py): paper (world frame, joint targets: the published policy) or centric (cloud, TCP and
            trajectory relative to the contact point, the cloud cropped to a ball around it, TCP targets
            executed through IK; see afford_studio/policy/layout.py), or aligned (centric, with the frame
            turned onto the trajectory: a door hinged on any side looks the same to the policy), or
            aligned_up (aligned, its state also holding the world's up axis in that frame), or
            aligned_world (aligned_up, plus the robot base's offset from the contact in the frame).
        crop_radius: override the centric / aligned layout's crop radius (metres).
        steps: total optimizer steps (overrides the preset; takes precedence over epochs).
        epochs: total epochs (used when steps is not given and the preset counts epochs).
        batch_size: override the preset's batch size.
        n_points: points per cloud (the dataset must hold at least this many; a prefix is used).
        lr: override the learning rate.
        seed: run seed (weights, batch order, noise).
        checkpoint_every: checkpoint period in optimizer steps.
        normalize_affordance: min-max normalize the affordance (the release fed it raw).
        prediction_type: what the network predicts: epsilon (the paper) or sample (DP3's default).
        device: cuda or cpu (default: cuda when available).
        threads: torch CPU threads (default: torch's choice).
        stop_at: stop after this many total steps (a planned interruption; rerun to continue).
        splits: train on the store's episodes of these object splits only (as recorded by collect:
            seen_instance, extra_train, scaled_train, family_train), so one store serves several protocols;
            default: every episode.
        progress: show a tqdm progress bar.
    """
    import torch

    from afford_studio.policy.config import preset as make_preset
    from afford_studio.policy.train import train_policy

    from afford_studio.errors import UsageError

    if threads is not None:
        if threads < 1:
            raise UsageError("--threads", f"needs at least 1 thread, got {threads}")
        torch.set_num_threads(threads)
    overrides = {
        k: v
        for k, v in dict(
            batch_size=batch_size, n_points=n_points, lr=lr, seed=seed, checkpoint_every=checkpoint_every,
            normalize_affordance=normalize_affordance, prediction_type=prediction_type, crop_radius=crop_radius,
        ).items()
        if v is not None
    }
    if steps is not None:
        overrides["max_steps"] = steps
    elif epochs is not None:
        overrides.update(epochs=epochs, max_steps=None)
    try:
        cfg = make_preset(preset, variant, recipe=recipe, layout=layout, **overrides)
    except ValueError as e:  # a refused value (a zero batch, a NaN rate) or a layout the variant cannot take
        field = str(e).split(" ", 1)[0]
        option = {"max_steps": "--steps"}.get(field, f"--{field.replace('_', '-')}")
        raise UsageError(option if field in overrides or field in ("max_steps", "epochs") else "--layout",
                         str(e)) from None
    from afford_studio.pathcheck import check_disjoint

    check_disjoint("--out", out, [("--data", data)])  # a run folder inside the store, or the store in it
    check_run_output(Path(out))
    if splits:
        from afford_studio.assets.splits import normalize_split

        try:
            splits = tuple(dict.fromkeys(normalize_split(s, extra=True) for s in splits))
        except ValueError as e:
            raise UsageError("--splits", str(e).split(": ", 1)[-1]) from None
    try:
        result = train_policy(cfg, data, out, device=device, stop_at=stop_at, progress=progress,
                              splits=splits or None)
    except KeyboardInterrupt as e:
        print(f"afford-studio train: {e}")
        raise SystemExit(130) from None
    state = "resumed from step %d, " % result.resumed_from if result.resumed_from else ""
    print(
        f"{state}{result.step}/{result.total_steps} steps, final loss {result.final_loss:.4f}, "
        f"{result.seconds:.0f} s; policy: {result.policy_path}; curve: {Path(out) / 'loss.png'}"
    )


#: what the trainer writes at the top of its run folder (any of them marks a folder as a run)
RUN_FILES = ("run.json", "latest.json", "policy.json", "policy.safetensors", "checkpoints", "loss.png")


def check_run_output(out: Path) -> None:
    """``train --out`` before any work: missing, an empty folder or a run folder of ours (a user's folder
    would get its ``loss.png`` / ``policy.json`` replaced), and its ``checkpoints/`` and step folders real
    folders inside it: the trainer prunes old step folders there, and through a link it would delete
    another run's checkpoints."""
    from afford_studio.errors import UsageError

    if out.is_symlink() and not out.exists():
        raise UsageError("--out", f"{out} is a dangling symlink")
    if not out.exists():
        return
    if not out.is_dir():
        raise UsageError("--out", f"{out} exists and is not a folder (a run folder)")
    names = {p.name for p in out.iterdir()}
    if names and not names & set(RUN_FILES):
        raise UsageError("--out", f"{out} is a non-empty folder that is not a training run (none of "
                                  f"{', '.join(RUN_FILES)}); choose another --out")
    ck = out / "checkpoints"
    if ck.is_symlink() or (ck.exists() and not ck.is_dir()):
        raise UsageError("--out", f"{ck} is {'a symlink' if ck.is_symlink() else 'not a folder'}; the trainer "
                                  "deletes old step folders there, so it must be the run's own folder")
    if ck.is_dir():
        for p in sorted(ck.iterdir()):
            if p.name.startswith("step_") and p.is_symlink():
                raise UsageError("--out", f"{p} is a symlink; a step folder the trainer replaces or prunes must be "
                                          "the run's own folder")


def bench_policy(
    json: Path | None = None,
    preset: Literal["cpu", "paper"] = "cpu",
    threads: int = 1,
    repeats: int = 20,
    device: str = "cpu",
    warmup: int = 3,
    layouts: tuple[LayoutName, ...] = LAYOUT_NAMES,
) -> dict:
    """Batch-1 latency of point encoding + DDIM sampling (+ IK for TCP layouts), unguided vs guided, per
    layout in one run (targets: ratio <= 1.3, unguided <= 50 ms).

    Args:
        json: write the numbers to this JSON file too.
        preset: which policy size to time (untrained weights; latency does not depend on them).
        threads: torch CPU threads (1 is fastest at batch 1 here; 2 threads collapse under competing load).
        repeats: timed repetitions per mode (median reported).
        device: cpu or cuda.
        warmup: untimed runs per mode first.
        layouts: the observation / action layouts to time, one after the other (``train --layout``).
    """
    from afford_studio.policy.bench import run_bench

    runs = {name: run_bench(preset=preset, threads=threads, repeats=repeats, device=device, warmup=warmup,
                            layout=name) for name in layouts}
    res = dict(runs[layouts[0]], layouts=runs) if layouts else {"layouts": {}}
    print(_json.dumps(runs, indent=2))
    for name, r in runs.items():
        print(f"{name:8s} unguided {r['unguided_ms']:6.1f} ms  guided {r['guided_ms']:6.1f} ms  "
              f"(cpu {r['cpu_ms']['unguided']:.1f} / {r['cpu_ms']['guided']:.1f} ms; load {r['loadavg_1min']})")
    if json is not None:
        from afford_studio.policy.checkpoint import atomic_write_json

        atomic_write_json(Path(json), res)
    return res


def route(
    default: Path,
    out: Path,
    vertical_hinge: Path | None = None,
    horizontal_hinge: Path | None = None,
    floor_hinge: Path | None = None,
    straight: Path | None = None,
) -> None:
    """Compose a routed checkpoint: ``default``'s policy, and one member per motion kind of the transferred
    trajectory that should run another policy (a side-hinged door: ``--vertical-hinge``; a drop-down door:
    ``--horizontal-hinge``; a drop-down door hinged near the floor: ``--floor-hinge``, which falls back to the
    horizontal-hinge member, then the default, where it is not given; a drawer: ``--straight``). Each policy folder's ``policy.safetensors`` and
    ``policy.json`` (and ``loss.png``) are copied: into ``out`` for the default, into ``out/<kind>/`` for a
    member, with a ``routes.json`` naming them. The members must observe alike (points, frames, chunking).
    ``out`` must not exist yet; it appears only once the whole checkpoint has been checked.

    Args:
        default: Policy folder for every motion kind not routed (a training run or a checkpoint folder).
        out: The routed checkpoint folder to write.
        vertical_hinge: Policy folder for trajectories turning about an upright hinge.
        horizontal_hinge: Policy folder for trajectories turning about a lying hinge.
        floor_hinge: Policy folder for trajectories turning about a lying hinge near the floor (its centre less
            than affordance.motion.FLOOR_HINGE_HEIGHT above the robot base).
        straight: Policy folder for straight pulls.
    """
    import os
    import shutil

    from afford_studio.errors import UsageError
    from afford_studio.io import atomic_write_json
    from afford_studio.policy.routing import ROUTES_FILE, ROUTES_FORMAT, check_routed

    members = {k: Path(v) for k, v in (("vertical_hinge", vertical_hinge), ("horizontal_hinge", horizontal_hinge),
                                       ("floor_hinge", floor_hinge), ("straight", straight)) if v is not None}
    if not members:
        raise UsageError("--vertical-hinge", "name at least one member (--vertical-hinge, --horizontal-hinge, "
                                             "--floor-hinge or --straight); a checkpoint of one policy needs no routes")
    out = Path(out)
    if out.exists() or out.is_symlink():
        raise UsageError("--out", f"{out} exists; a routed checkpoint is written to a new folder")
    sources = {"--default": Path(default), **{f"--{k.replace('_', '-')}": p for k, p in members.items()}}
    for opt, src in sources.items():
        for name in ("policy.safetensors", "policy.json"):
            f = src / name
            if not f.is_file() or f.is_symlink():
                raise UsageError(opt, f"{f} is not a regular file; name a finished training run or a checkpoint "
                                      "folder (policy.safetensors and policy.json)")
    from afford_studio.policy.checkpoint import check_checkpoint
    from afford_studio.policy.routing import check_alike

    base = check_checkpoint(default)  # before anything is written: every policy loads, and they observe alike
    for k, p in members.items():
        check_alike(base, k, check_checkpoint(p), p)
    if not out.parent.is_dir():
        raise UsageError("--out", f"{out.parent} is not a folder")
    tmp = out.parent / f".{out.name}.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        for dst, src in ((tmp, Path(default)), *((tmp / k, p) for k, p in members.items())):
            dst.mkdir(parents=True)
            for name in ("policy.safetensors", "policy.json", "loss.png"):
                if (src / name).is_file() and not (src / name).is_symlink():
                    shutil.copyfile(src / name, dst / name)
        atomic_write_json(tmp / ROUTES_FILE, {"format": ROUTES_FORMAT, "routes": {k: k for k in members}})
        check_routed(tmp)
        tmp.rename(out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)  # our own staging folder (named by this process)
    print(f"wrote {out}: " + ", ".join(f"{k} -> {p}" for k, p in members.items()) + f", otherwise {default}")
