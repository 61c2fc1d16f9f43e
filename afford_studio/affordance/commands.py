"""CLI commands of the affordance layer: ``memory``, ``transfer``, ``transfer-bench``."""

from __future__ import annotations

import json as _json
import sys
from pathlib import Path
from typing import Literal

import tyro


def _dataset_infos(path: Path) -> list[dict]:
    """The committed episodes of one dataset, or ``DatasetError`` naming it (nothing is written yet)."""
    from afford_studio.data.replay import episode_infos
    from afford_studio.errors import DatasetError

    path = Path(path)
    if not path.exists():
        raise DatasetError(path, "dataset does not exist")
    try:
        infos = episode_infos(path)
    except Exception as exc:  # zarr raises many types for a folder that is not a store
        raise DatasetError(path, f"not a readable replay store ({exc.__class__.__name__}: {exc})") from None
    if not infos:
        raise DatasetError(path, "holds no committed episodes")
    return infos


def add_demo_episode(mem, path: Path, info: dict, encoder=None):
    """Add episode ``info["episode"]`` of dataset ``path`` (first-frame scene, demonstrated contact and
    trajectory) to memory ``mem`` under a stable id (re-adding replaces it). ``info``: one
    ``episode_infos`` dict. Returns the entry."""
    from afford_studio.data.replay import load_episode_scene

    ep = int(info["episode"])
    oid = str(info.get("object_id") or f"{info.get('category')}-{info.get('seed')}")
    sc = load_episode_scene(path, ep)
    return mem.add(str(info.get("task")), sc.meta["contact"], sc.meta["trajectory"], sc,
                   category=str(info.get("category", "")), object_id=oid, split=str(info.get("split", "")),
                   part=str(info.get("part", "")), origin=f"demo:{Path(path).name}#{ep}",
                   entry_id=f"{info.get('task')}-{oid}-{Path(path).stem}-{ep:05d}",
                   meta={k: info.get(k) for k in ("level", "noise_seed", "attempt") if k in info},
                   encoder=encoder, overwrite=True)


def build_memory_from_demos(data: list[Path], out: Path, append: bool = False, per_object: int = 0,
                            encoder: str | None = None, progress: bool = True) -> tuple[int, list[str]]:
    """Add one entry per demonstration episode (first-frame scene, contact, trajectory) of the zarr datasets.

    Every dataset is validated before ``out`` is touched (``DatasetError``); ``out`` must be missing, empty
    or a memory (``UsageError``). Without ``append`` the new memory is built under a temp name and swapped
    in whole, so a failed build leaves the old one. With ``append`` the entries are committed to the
    existing memory's index under its lock (other writers keep theirs).

    Returns (entries written, problems). ``per_object`` > 0 keeps at most that many episodes per object."""
    from afford_studio.affordance.memory import AffordanceMemory, check_memory_output
    from afford_studio.io import atomic_folder
    from afford_studio.perception.features import make_global_encoder

    out = Path(out)
    all_infos = [(Path(path), _dataset_infos(path)) for path in data]  # raises before anything is written
    check_memory_output(out, append)
    enc = make_global_encoder(encoder)
    if not append:
        with atomic_folder(out) as tmp:
            n, problems = _build_into(AffordanceMemory(tmp), all_infos, per_object, enc, progress)
            if n == 0:
                from afford_studio.errors import DatasetError

                raise DatasetError(", ".join(str(p) for p, _ in all_infos),
                                   "no episode could be added (" + "; ".join(problems[:3]) + ")")
        return n, problems
    return _build_into(AffordanceMemory(out), all_infos, per_object, enc, progress)


def build_render_memory(memory_dir: Path, tasks=None, split: str = "seen_instance", progress: bool = True) -> int:
    """Memory entries from first frames of a split's objects (the training objects by default; ``extra_train`` /
    ``scaled_train`` / ``family_train``: the extended / scaled / families protocol's), with the catalog's ground-truth affordances; objects already in the memory
    for the task are skipped. Returns the memory's size."""
    from tqdm import tqdm

    from afford_studio.affordance.memory import AffordanceMemory
    from afford_studio.assets.splits import TASKS, task_splits
    from afford_studio.sim.tasks import render_task_scene

    mem = AffordanceMemory(memory_dir)
    have = {e.object_id + "/" + e.task for e in mem}
    todo = [e for t in (tasks or TASKS) for e in task_splits(t, split) if f"{e.object_id}/{e.task}" not in have]
    for entry in tqdm(todo, desc="demo memory", disable=not progress or not todo):
        ts = render_task_scene(entry.task, entry.category, entry.seed, level="easy", noise_seed=0, part=entry.part)
        mem.add(entry.task, ts.contact, ts.trajectory, ts.scene, category=entry.category, object_id=entry.object_id,
                split=entry.split, part=entry.part, origin="render")
    return len(mem)


def _build_into(mem, all_infos, per_object: int, enc, progress: bool) -> tuple[int, list[str]]:
    from tqdm import tqdm

    problems: list[str] = []
    n = 0
    jobs = []
    for path, infos in all_infos:
        counts: dict[str, int] = {}
        for info in infos:
            oid = str(info.get("object_id") or f"{info.get('category')}-{info.get('seed')}")
            counts[oid] = counts.get(oid, 0) + 1
            if per_object and counts[oid] > per_object:
                continue
            jobs.append((path, info, oid))
    with mem.batch():
        for path, info, oid in tqdm(jobs, desc="memory build", disable=not progress, unit="episode"):
            ep = int(info["episode"])
            try:
                add_demo_episode(mem, path, info, enc)
                n += 1
            except Exception as exc:
                problems.append(f"{path} episode {ep}: {exc.__class__.__name__}: {exc}")
    mem.features(enc)  # consolidated feature cache
    return n, problems


def memory(
    action: tyro.conf.Positional[Literal["build", "list", "add", "remove", "repair"]] = "list",
    out: Path = Path("workspace/memory"),
    data: list[Path] = [],
    append: bool = False,
    per_object: int = 0,
    task: str | None = None,
    scene: Path | None = None,
    contact: tuple[float, float, float] | None = None,
    trajectory: Path | None = None,
    category: str = "",
    object_id: str = "",
    entry: str | None = None,
    encoder: str = "effnet-lite0",
    json: bool = False,
    split: str | None = None,
) -> None:
    """The affordance memory: build it from demonstrations, list, add or remove entries, repair after a crash.

    Args:
        action: build (from --data zarr datasets), list, add (one scene folder + affordance), remove (--entry),
            repair (put complete entries missing from the index back, delete crash leftovers; never
            deletes a complete entry).
        out: the memory folder.
        data: zarr demonstration datasets (build).
        append: build adds to an existing memory instead of replacing it.
        per_object: build keeps at most this many episodes per object (0 = all).
        task: task of the entry (add) or filter (list).
        scene: scene folder of the entry (add; its mask.png is the object mask).
        contact: world contact point x y z (add; default: the scene's meta.json "contact").
        trajectory: JSON file with the (N, 3) world trajectory (add; default: meta.json "trajectory").
        category: object category (add).
        object_id: object instance id (add).
        entry: entry id (remove; add: the id to write).
        encoder: appearance encoder for the features ("effnet-lite0" or "clip:<weights>[@model]").
        json: list prints JSON.
        split: build from renders of this split's objects instead of --data (as ``prepare`` builds the
            studio's memory): train, extra_train (the extended protocol's added training objects), scaled_train or family_train; with
            --task, that task only. Adds to --out (objects already in it are skipped).
    """
    from afford_studio.affordance.memory import is_memory_folder
    from afford_studio.errors import UsageError

    if action == "build":
        _memory_build(out, data, append, per_object, task, encoder, split)
        return
    if action in ("repair", "remove", "list") and Path(out).is_dir() and not is_memory_folder(Path(out)):
        raise UsageError(out, "not an afford-studio memory (no index.json of ours, no entries/ folder)")
    if action == "repair":
        _memory_repair(out)
    elif action == "add":
        _memory_add(out, scene, task, contact, trajectory, category, object_id, entry, encoder)
    elif action == "remove":
        _memory_remove(out, entry)
    else:
        _memory_list(out, task, json)


def _memory_build(out: Path, data: list[Path], append: bool, per_object: int, task: str | None, encoder: str,
                  split: str | None) -> None:
    """``memory build``: from renders of a split's objects (``--split``) or from demonstration stores (``--data``)."""
    from afford_studio.affordance.memory import AffordanceMemory, check_memory_output
    from afford_studio.errors import UsageError

    if split is not None:
        from afford_studio.assets.splits import normalize_split, normalize_task

        try:
            tasks = [normalize_task(task)] if task else None
            split = normalize_split(split, extra=True)
        except ValueError as exc:
            raise UsageError("--split/--task", str(exc)) from None
        if data:
            raise UsageError("--data", "give --data or --split, not both")
        check_memory_output(out, append=True)
        n = build_render_memory(out, tasks, split)
        print(f"{out}: {n} entries")
        return
    if not data:
        raise UsageError("--data", "memory build needs --data FILE.zarr [FILE.zarr ...]")
    from afford_studio.pathcheck import check_disjoint

    check_disjoint("--out", out, [("--data", d) for d in data])  # the memory replaces --out whole
    n, problems = build_memory_from_demos(list(data), out, append=append, per_object=per_object, encoder=encoder)
    for p in problems:
        print(f"warning: {p}", file=sys.stderr)
    print(f"wrote {n} entries to {out} ({len(AffordanceMemory(out, create=False))} in total)")
    if n == 0:
        raise SystemExit(1)


def _memory_repair(out: Path) -> None:
    """``memory repair``: complete entries missing from the index go back in, crash leftovers go."""
    from afford_studio.affordance.memory import AffordanceMemory

    mem = AffordanceMemory(out, create=False)
    done = mem.repair()
    print(f"{out}: {len(done)} repairs" + ("".join(f"\n  {d}" for d in done) if done else "") +
          f"\n{len(mem)} entries in the index")


def _memory_add(out: Path, scene: Path | None, task: str | None, contact, trajectory: Path | None, category: str,
                object_id: str, entry: str | None, encoder: str) -> None:
    """``memory add``: one scene folder with its affordance (from the options or the scene's meta.json)."""
    from afford_studio.affordance.memory import AffordanceMemory, check_entry_id, check_memory_output
    from afford_studio.errors import UsageError, load_json_file
    from afford_studio.perception.features import make_global_encoder
    from afford_studio.perception.rgbd import load_scene

    if scene is None or task is None:
        raise UsageError("--scene/--task", "memory add needs --scene DIR and --task T")
    if entry is not None:
        check_entry_id(entry)
    check_memory_output(out, append=True)
    sc = load_scene(scene)
    c = contact if contact is not None else sc.meta.get("contact")
    tau = load_json_file(trajectory, UsageError) if trajectory else sc.meta.get("trajectory")
    if c is None or tau is None:
        raise UsageError(scene, "give --contact and --trajectory (or put them in the scene's meta.json)")
    if sc.mask is None:
        raise UsageError(Path(scene) / "mask.png", "file is missing (a memory entry needs the object mask)")
    import numpy as np

    # shape and finiteness before the encoder loads, naming where each value came from
    for name, v, n, src in (("contact", c, 3, "--contact" if contact is not None else Path(scene) / "meta.json"),
                            ("trajectory", tau, None, trajectory or Path(scene) / "meta.json")):
        try:
            a = np.asarray(v, dtype=np.float64)
        except (TypeError, ValueError, OverflowError):
            a = None
        ok = a is not None and (a.shape == (3,) if n else (a.ndim == 2 and a.shape[1] == 3 and len(a) >= 1))
        if not ok:
            raise UsageError(src, f"the {name} must be {'3 numbers' if n else 'an (N, 3) list of numbers'}")
        if not np.all(np.isfinite(a)):
            raise UsageError(src, f"the {name} holds NaN or inf")
    enc = make_global_encoder(encoder)
    mem = AffordanceMemory(out)
    try:
        e = mem.add(task, c, tau, sc, category=category or sc.meta.get("category", ""),
                    object_id=object_id or sc.meta.get("object_id", ""), origin=f"scene:{scene}", entry_id=entry,
                    encoder=enc)
    except ValueError as exc:
        raise UsageError(scene, str(exc)) from None
    print(f"added {e.id} to {out} ({len(mem)} entries)")


def _memory_remove(out: Path, entry: str | None) -> None:
    """``memory remove --entry ID``."""
    from afford_studio.affordance.memory import AffordanceMemory, check_entry_id
    from afford_studio.errors import UsageError

    if not entry:
        raise UsageError("--entry", "memory remove needs --entry ID")
    check_entry_id(entry)
    mem = AffordanceMemory(out, create=False)
    mem.remove(entry)
    print(f"removed {entry} ({len(mem)} entries left)")


def _memory_list(out: Path, task: str | None, as_json: bool) -> None:
    """``memory list``: the entries (of ``task``), as a table or JSON."""
    from afford_studio.affordance.memory import AffordanceMemory

    mem = AffordanceMemory(out, create=False)
    rows = [e.light() | {"path": str(e.path)} for e in mem.by_task(task)]
    if as_json:
        print(_json.dumps({"memory": str(out), "entries": rows, "skipped": mem.skipped}, indent=1))
        return
    print(f"{out}: {len(mem)} entries, tasks: {', '.join(mem.tasks()) or '-'}" +
          (f", {len(mem.skipped)} unreadable (skipped)" if mem.skipped else ""))
    print(f"{'id':44s} {'task':11s} {'category':16s} {'object':20s} contact")
    for r in rows:
        c = ", ".join(f"{v:.3f}" for v in r["contact"])
        print(f"{r['id']:44s} {r['task']:11s} {r['category']:16s} {r['object_id']:20s} ({c})")


#: an object mask must cover at least this many pixels with depth (the part segmentation needs 20 points)
MIN_OBJECT_PIXELS = 20
#: a manual contact pixel must have depth within this many pixels (the static stage's snap radius)
CONTACT_PIXEL_SNAP_PX = 50.0


def check_contact_pixel(sc, pixel: tuple[int, int], where) -> None:
    """Refuse a contact pixel (u, v) outside the image, or one with no depth reading within
    ``CONTACT_PIXEL_SNAP_PX`` (a hole or the sky: the contact would land on whatever lies metres away)."""
    from afford_studio.affordance.static import nearest_mask_pixel
    from afford_studio.errors import UsageError

    u, v = pixel
    H, W = sc.depth.shape
    if not (0 <= u < W and 0 <= v < H):
        raise UsageError("--contact-pixel", f"({u}, {v}) lies outside the {W} x {H} image of {where}")
    if nearest_mask_pixel(sc.depth > 0, v, u, CONTACT_PIXEL_SNAP_PX) is None:
        raise UsageError("--contact-pixel", f"({u}, {v}) of {where} has no depth reading within "
                                            f"{CONTACT_PIXEL_SNAP_PX:g} pixels")


def transfer(
    scene: Path,
    task: str,
    memory: Path = Path("workspace/memory"),
    json: Path | None = None,
    top_k: int = 5,
    contact_pixel: tuple[int, int] | None = None,
    encoder: str | None = None,
    dense: str | None = None,
    part: str | None = None,
) -> None:
    """Transfer an affordance from the memory into one RGB-D scene folder and print (or write) the result.

    Args:
        scene: scene folder (color/depth/camera[/mask]); without mask.png the object is segmented geometrically.
        task: a task name stored in the memory (OpenDoor, PullDrawer, ...).
        memory: the memory folder.
        json: write the result (contact, trajectory, source, scores, timings) to this file.
        top_k: retrieved entries.
        contact_pixel: manual override of the contact pixel (u v): recomputes part, rotation, trajectory.
        encoder: appearance encoder spec ("effnet-lite0", "clip:<local weights>[@model]"); default
            $AFFORD_STUDIO_ENCODER or effnet-lite0. Must match the one the memory's features were made with
            (features are cached per encoder, computed on first use).
        dense: dense feature spec ("xfeat,effnet", "dinov2:<local weights>,xfeat"); default $AFFORD_STUDIO_DENSE.
        part: designate the target part by its place in the object ("top drawer", "left door", "row 2",
            "row 1 column 2"); the choice is made among the parts that match.
    """
    from afford_studio.affordance.memory import AffordanceMemory
    from afford_studio.affordance.pipeline import TransferPipeline
    from afford_studio.affordance.static import StaticTransferError
    from afford_studio.affordance.structure import parse_designation
    from afford_studio.errors import UsageError
    from afford_studio.perception.features import make_global_encoder
    from afford_studio.perception.rgbd import load_scene
    from afford_studio.perception.segmentation import SegmentationError

    import numpy as np

    # every argument is checked before the pipeline loads its networks or touches the memory's caches
    from afford_studio.pathcheck import check_disjoint, check_output_file

    check_output_file("--json", json)
    check_disjoint("--json", json, [("--memory", memory), ("--scene", scene)], out_is_folder=False)
    if not 1 <= top_k <= 1000:
        raise UsageError("--top-k", f"must be in [1, 1000] retrieved entries, got {top_k}")
    try:
        designation = parse_designation(part) if part is not None else None
    except ValueError as exc:
        raise UsageError("--part", str(exc)) from None
    mem = AffordanceMemory(memory, create=False)
    if task not in mem.tasks():
        raise UsageError("--task", f"the memory {memory} has no entry of task {task[:80]!r} "
                                   f"(tasks: {', '.join(mem.tasks()) or 'none'})")
    sc = load_scene(scene)
    if sc.mask is not None and np.count_nonzero((sc.mask > 0) & (sc.depth > 0)) < MIN_OBJECT_PIXELS:
        raise UsageError(Path(scene) / "mask.png", f"the object mask covers fewer than {MIN_OBJECT_PIXELS} pixels "
                                                   "with depth; nothing to transfer onto")
    if contact_pixel is not None:
        check_contact_pixel(sc, contact_pixel, scene)
    enc = make_global_encoder(encoder)
    pipe = TransferPipeline(mem, top_k=top_k, encoder=enc, featurizer=dense)
    try:
        res = pipe.transfer(sc, task, part=designation)
    except SegmentationError as exc:  # no mask and nothing stands out of the scene (a flat wall, an empty table)
        raise SegmentationError(scene, f"no object found to transfer onto ({exc.problem})") from None
    except StaticTransferError as exc:
        if designation is None:
            raise
        raise UsageError(str(scene), str(exc)) from None
    if contact_pixel is not None:
        res = pipe.override(res, pixel=contact_pixel)
    s = res.summary()
    if json:
        from afford_studio.io import atomic_write_json

        atomic_write_json(json, s)
        print(f"wrote {json}")
    print(f"source {s['source']} ({s['source_category']}), retrieved {s['retrieved']}")
    print(f"contact {[round(v, 4) for v in s['c3d']]} pixel {s['c2d']}, ICP fitness {s['fitness']:.3f}, scale {s['scale']:.2f}")
    print("trajectory " + " ".join(f"({p[0]:.3f},{p[1]:.3f},{p[2]:.3f})" for p in s["tau"]))
    print("timings " + ", ".join(f"{k} {v:.3f}s" for k, v in s["timings"].items()))
    for w in s["warnings"]:
        print(f"check this transfer: {w}")


def transfer_bench(
    task: str,
    json: Path,
    set: Literal["dev", "test"] | None = None,
    seed: int = 0,
    instances: int | None = None,
    poses: int = 2,
    memory_poses: int = 2,
    level: Literal["none", "easy", "median", "hard"] = "easy",
    levels: list[Literal["none", "easy", "median", "hard"]] = [],
    cache: Path | None = None,
    variants: list[str] | None = None,
    figure: Path | None = None,
    rotation: Literal["frame", "icp"] = "frame",
    scale_mode: Literal["arc", "none", "part"] = "arc",
    refine: bool = True,
    part_choice: Literal["structure", "parts", "feature", "legacy"] = "structure",
    encoder: str | None = None,
    dense: str | None = None,
    overrides: bool = False,
    robustness: bool = False,
    placements: list[Literal["easy", "median", "hard", "workspace"]] = ["easy", "median", "hard", "workspace"],
    memories: list[Literal["full", "one_per_object", "own_only", "own_plus_one", "with_others", "without_own"]] = [
        "full", "one_per_object", "own_only", "own_plus_one", "with_others", "without_own"],
    robust_poses: int = 3,
    unseen: int = 0,
    families: bool = False,
    family_instances: int = 10,
    family: list[str] = [],
) -> None:
    """Affordance-transfer benchmark: memory from the training instances, transfer into seen instances (new
    poses), unseen instances and unseen categories; writes per-split errors, wrong-part rates and timings.
    With --robustness, the part choice's robustness benchmark instead (robustness.py): the training objects
    (and --unseen new instances) over --placements, each with every memory of --memories, wrong-part rates
    with intervals per memory and placement, every candidate's scores logged per scene; needs --set.

    Args:
        task: a registered task (OpenDoor, PullDrawer, ...), or "all" (every task).
        json: output JSON file (one result per task and level under "runs").
        set: the seed protocol: "dev" (tune here) or "test" (report here, never tune); 15 new instances x 2
            poses per unseen split, the 5 training objects x 6 poses for seen instances (bench.py documents
            the seed ranges). Without --set the older protocol (--seed, --instances, --poses).
        seed: (no --set) changes poses, and for seed != 0 the unseen instances/categories' object seeds.
        instances: objects per unseen split (default 15 with --set, 5 without).
        poses: (no --set) poses (noise draws) per object.
        memory_poses: memory entries per training object (different poses).
        level: object/robot placement noise (one level).
        levels: several levels in one call (overrides --level), e.g. --levels easy median hard.
        cache: folder caching rendered first frames and ground truth (resumable).
        variants: ablations to run on the same scenes (bench.VARIANTS names; default: none with --set, all without).
        figure: PNG histogram of contact errors per split (default: next to --json).
        rotation: default pipeline rotation (frame or icp).
        scale_mode: default pipeline trajectory scale (arc, none, part).
        refine: default pipeline handle refinement.
        part_choice: structure (the part in the same place of the object's structure as the source's, the
            default), parts (part descriptions voted over the top sources + the demonstrations' spatial prior),
            feature (best feature match's handle), legacy (earlier cues).
        encoder: appearance encoder spec (default $AFFORD_STUDIO_ENCODER or effnet-lite0).
        dense: dense feature spec (default $AFFORD_STUDIO_DENSE or "xfeat,effnet").
        overrides: also benchmark corrections: per scene three clicks (the ground truth's pixel, a random object
            point, a pixel near the ground truth) corrected by ``override`` with the full registration and the
            fast correction path, errors and deviation side by side (bench.py's module doc).
        robustness: run the part-choice robustness benchmark (module doc of robustness.py) instead.
        placements: (--robustness) noise levels, and "workspace" (the object moved over the reachable workspace).
        memories: (--robustness) memory compositions.
        robust_poses: (--robustness) poses per object and placement.
        unseen: (--robustness) new instances of the training categories added to the training objects.
        families: run the family benchmark (family_bench.py) instead: the held-out families and each training
            category left out of the memory in turn; needs --set.
        family_instances: (--families) instances per family (x --poses easy-level poses each).
        family: (--families) only these families or left-out training categories, each with the pose seeds
            it has in the full run (default: all).
    """
    if family and not families:
        from afford_studio.errors import UsageError

        raise UsageError("--family selects rows of the family benchmark: add --families")
    if families:
        return _family_bench(task, json, set, family_instances, poses, cache, variants,
                             {"rotation": rotation, "scale_mode": scale_mode, "refine": refine,
                              "part_choice": part_choice, "encoder": encoder, "featurizer": dense}, family)
    if robustness:
        return _robustness_bench(task, json, set, placements, memories, robust_poses, unseen, cache, variants,
                                 {"rotation": rotation, "scale_mode": scale_mode, "refine": refine,
                                  "part_choice": part_choice, "encoder": encoder, "featurizer": dense})
    from afford_studio.affordance.bench import (VARIANTS, contact_histogram_png, override_table, run_transfer_bench,
                                                summary_table)
    from afford_studio.assets.splits import TASKS, normalize_task
    from afford_studio.io import atomic_write_json

    tasks = list(TASKS) if task.lower() == "all" else [normalize_task(task)]
    lv = list(levels) or [level]
    if variants is None:
        variants = [] if set else list(VARIANTS)
    runs = []
    for t in tasks:
        for lvl in lv:
            res = run_transfer_bench(t, seed=seed, instances=instances if instances is not None else (None if set else 5),
                                     poses=poses, memory_poses=memory_poses, level=lvl, cache=cache,
                                     variants=list(variants), set_name=set,
                                     pipeline_kwargs={"rotation": rotation, "scale_mode": scale_mode, "refine": refine,
                                                      "part_choice": part_choice, "encoder": encoder,
                                                      "featurizer": dense}, overrides=overrides)
            print(summary_table(res), flush=True)
            if overrides:
                print(override_table(res), flush=True)
            runs.append(res)
            json.parent.mkdir(parents=True, exist_ok=True)
            out = runs[0] if len(runs) == 1 and len(tasks) * len(lv) == 1 else {"runs": runs}
            atomic_write_json(json, out)  # after every run: a crash keeps the finished ones
    fig = figure or json.with_suffix(".png")
    contact_histogram_png(runs, fig)
    print(f"wrote {json} and {fig}")


def _variant_pipelines(kw: dict, variants) -> dict[str, dict]:
    """{"default": the command's pipeline keywords, each variant: those plus ``bench.VARIANTS[variant]``};
    an unknown variant is a one-line refusal."""
    from afford_studio.affordance.bench import VARIANTS
    from afford_studio.errors import UsageError

    bad = [v for v in (variants or []) if v not in VARIANTS]
    if bad:
        raise UsageError(f"unknown variant(s) {', '.join(bad)}; choose from {', '.join(sorted(VARIANTS))}")
    pipes = {"default": {k: v for k, v in kw.items() if v is not None}}
    pipes.update({v: {**pipes["default"], **VARIANTS[v]} for v in (variants or [])})
    return pipes


def _per_task(task: str, json: Path, run, table) -> None:
    """``run(task)`` for the task (or both with "all"), each result's ``table`` printed and the JSON rewritten
    after every task (a crash keeps the finished ones)."""
    from afford_studio.assets.splits import TASKS, normalize_task
    from afford_studio.io import atomic_write_json

    tasks = list(TASKS) if task.lower() == "all" else [normalize_task(task)]
    runs = []
    for t in tasks:
        res = run(t)
        print(table(res), flush=True)
        runs.append(res)
        json.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_json(json, runs[0] if len(tasks) == 1 else {"runs": runs})
    print(f"wrote {json}")


def _robustness_bench(task, json, set, placements, memories, poses, unseen, cache, variants, kw) -> None:
    from afford_studio.affordance.robustness import robustness_table, run_robustness_bench
    from afford_studio.errors import UsageError

    if set is None:
        raise UsageError("transfer-bench --robustness needs --set dev or --set test")
    if poses < 1 or unseen < 0:
        raise UsageError(f"--robust-poses must be >= 1 and --unseen >= 0, got {poses} and {unseen}")
    pipes = _variant_pipelines(kw, variants)
    _per_task(task, json, lambda t: run_robustness_bench(t, set, placements=list(placements), memories=list(memories),
                                                         poses=poses, unseen=unseen, cache=cache, pipelines=pipes),
              robustness_table)


def _family_bench(task, json, set, n, poses, cache, variants, kw, only=()) -> None:
    from afford_studio.affordance.family_bench import family_plan, family_table, run_family_bench
    from afford_studio.assets.splits import TASKS, normalize_task
    from afford_studio.errors import UsageError

    if set is None:
        raise UsageError("transfer-bench --families needs --set dev or --set test")
    if n < 1 or poses < 1:
        raise UsageError(f"--family-instances and --poses must be >= 1, got {n} and {poses}")
    only = list(only) or None
    if only is not None:  # every name must be a row of every task run, before any scene is rendered
        for t in (TASKS if task == "all" else [normalize_task(task)]):
            try:
                family_plan(t, set, 0, only=only)
            except ValueError as exc:
                raise UsageError(f"--family: {exc}") from None
    pipes = _variant_pipelines(kw, variants)
    _per_task(task, json, lambda t: run_family_bench(t, set, n=n, poses=poses, cache=cache, pipelines=pipes,
                                                     only=only), family_table)
