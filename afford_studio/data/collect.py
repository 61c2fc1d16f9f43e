"""Collect scripted-expert demonstrations into a zarr replay store, resumably, with worker processes.

Attempt ``i`` of a collection is fully determined by ``(task, split, level, seed, i)``: it uses object
``entries[i % len(entries)]`` and noise seed ``afford_studio.seeds.demo_noise_seed(seed, i)``. Finished attempts are appended
(successes) or recorded as failed, each atomically, by the main process only; a new call on the same
``--out`` skips every attempt already stored, so an interrupted run resumes without duplicates and a
crash loses at most the episodes in flight.

Workers: every process (the main one with ``workers=1``, or each spawn worker) holds one ``DemoWorker``
for its life: its ``ScenePool`` keeps SAPIEN's render system, so only the first attempt pays the 5-14 s
renderer start; each attempt still gets a new PhysX world, so attempt ``i`` is the same demo whichever
worker runs it and whatever ran before (resuming is exact).

Cameras: the first frame (the scene stored with each episode, the one affordance transfer sees) comes
from the ``width`` x ``height`` capture camera (640x480); the per-step point clouds from the observation
camera at ``obs_width`` x ``obs_height`` (320x240 by default: after the workspace crop it still holds far
more than the 16 x n_points the FPS pre-sample draws from). The store's root attrs say which:
``obs_resolution`` [w, h], ``capture_resolution`` [w, h], ``control_hz``, ``point_cloud_frame``; a store
written before these existed made its clouds with its capture camera (``store_obs_resolution``).
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import sys
import time
from dataclasses import dataclass

import numpy as np

from afford_studio.seeds import demo_noise_seed

log = logging.getLogger(__name__)

STORE_ATTRS = ("obs_resolution", "capture_resolution", "control_hz", "point_cloud_frame")


@dataclass(frozen=True)
class CollectSpec:
    task: str
    split: str
    level: str
    seed: int
    n_points: int
    width: int  # capture camera (first frame)
    height: int
    category: str | None = None  # restrict to one object (object-specific training) ...
    instance: int | None = None  # ... of this category and instance seed
    obs_width: int = 320  # observation camera (point clouds)
    obs_height: int = 240
    fast: bool = True  # False: the reference path (own scene per attempt, clouds from the capture camera)
    image_height: int | None = None  # --store-images: per-step frames this many rows high (None = none)

    def sim_config(self):
        from afford_studio.sim.scene import CameraConfig, SimConfig

        obs = (self.obs_width, self.obs_height) if self.fast else None
        return SimConfig(render="on", camera=CameraConfig(width=self.width, height=self.height), obs_resolution=obs)

    def store_attrs(self) -> dict:
        """What the store's root attrs say about how its clouds were made."""
        cfg = self.sim_config()
        obs = cfg.obs_resolution or (self.width, self.height)
        return {"obs_resolution": [int(obs[0]), int(obs[1])], "capture_resolution": [self.width, self.height],
                "control_hz": float(cfg.control_hz), "point_cloud_frame": "world"}


def store_obs_resolution(path) -> tuple[int, int] | None:
    """The (width, height) of the camera that made a replay store's clouds: its ``obs_resolution`` attr,
    else (a store written before the attr) the size of its first episode's scene image, which came from
    the same camera then; None for a store with neither (e.g. synthetic data)."""
    import zarr

    from afford_studio.data.integrity import check_store_files

    check_store_files(path)  # a .zattrs linked to /dev/zero would otherwise be read until memory runs out
    try:
        root = zarr.open_group(str(path), mode="r")
    except Exception:
        return None
    res = root.attrs.get("obs_resolution")
    if res:
        return int(res[0]), int(res[1])
    for key in ("scenes/ep_00000/color", "meta/scenes/ep_00000/color"):  # format 2 / the older format 3
        try:
            h, w = root[key].shape[:2]
        except Exception:  # no committed episode with a scene there
            continue
        return int(w), int(h)
    return None


def spec_entries(spec: CollectSpec):
    """The catalog entries attempts cycle over: the split's objects, or the one named by the spec."""
    from afford_studio.assets.splits import task_splits

    entries = [e for e in task_splits(spec.task, spec.split)
               if (spec.category is None or e.category == spec.category)
               and (spec.instance is None or int(e.seed) == int(spec.instance))]
    if not entries:
        names = sorted({f"{e.category}-{e.seed}" for e in task_splits(spec.task, spec.split)})
        if not names:
            raise ValueError(f"split {spec.split} has no {spec.task} objects")
        raise ValueError(f"no {spec.task} object {spec.category}-{spec.instance} in split {spec.split} "
                         f"(it has {', '.join(names)})")
    return entries


def attempt_plan(spec: CollectSpec, entries, attempt: int):
    return entries[attempt % len(entries)], demo_noise_seed(spec.seed, attempt)


class DemoWorker:
    """One process's demo machinery: a ``ScenePool`` (the renderer kept between attempts). ``close()``."""

    def __init__(self):
        from afford_studio.sim.pool import ScenePool

        self.scenes = ScenePool()

    def run(self, spec: CollectSpec, attempt: int):
        """Run one attempt; returns ("ok", Episode) or ("fail", info)."""
        from afford_studio.data.recorder import EpisodeRecorder, image_size
        from afford_studio.demos.expert import run_expert
        from afford_studio.sim.tasks import TaskEnv

        entries = spec_entries(spec)
        entry, noise_seed = attempt_plan(spec, entries, attempt)
        t0 = time.perf_counter()
        env = TaskEnv(spec.task, entry, spec.level, seed=noise_seed, sim_config=spec.sim_config(),
                      n_points=spec.n_points, scenes=self.scenes if spec.fast else None)
        try:
            env.reset(seed=noise_seed, with_points=not spec.fast)
            first = env.capture()
            hw = None if spec.image_height is None else image_size(spec.image_height, (spec.height, spec.width))
            rec = EpisodeRecorder(env if hw else None, hw)
            res = run_expert(env, reset=False, on_step=rec.on_step)
            info = {**env.meta(), "noise_seed": int(noise_seed), "attempt": int(attempt), "opening": float(res.opening),
                    "success_step": int(res.success_step), "seconds": time.perf_counter() - t0,
                    "pitch_deg": float(res.plan.pitch) if res.plan else None}
            if not res.success:
                info["error"] = res.error or f"task test failed (opening {res.opening:.3f}, grasped {res.grasped})"
                return "fail", info
            return "ok", rec.finish(env, res, first, info)
        finally:
            env.close()

    def close(self) -> None:
        self.scenes.close()


_WORKER: DemoWorker | None = None  # this process's worker (made on first use, closed at exit)


def _process_worker() -> DemoWorker:
    global _WORKER
    if _WORKER is None:
        import atexit

        _WORKER = DemoWorker()
        atexit.register(_close_process_worker)
    return _WORKER


def _close_process_worker() -> None:
    global _WORKER
    w, _WORKER = _WORKER, None
    if w is not None:
        w.close()


def _episode(spec: CollectSpec, attempt: int):
    """Run one attempt in this process's ``DemoWorker``; returns ("ok", Episode) or ("fail", info)."""
    return _process_worker().run(spec, attempt)


def _worker(args):
    spec, attempt = args
    try:
        return attempt, *_episode(spec, attempt)
    except Exception as exc:  # a crash in one attempt is a failed attempt, not a dead collection
        log.exception("attempt %d crashed", attempt)
        return attempt, "fail", {"attempt": attempt, "error": f"{type(exc).__name__}: {exc}"}


def check_store_attrs(out, writer, spec: CollectSpec) -> dict:
    """The attrs this collection writes; raises ValueError naming the store when it already holds clouds
    made another way (another observation camera or control rate), before anything is written."""
    want = spec.store_attrs()
    if writer.n_episodes == 0:
        return want
    have = {k: writer.root.attrs.get(k) for k in STORE_ATTRS}
    if have["obs_resolution"] is None:
        legacy = store_obs_resolution(out)
        have["obs_resolution"] = list(legacy) if legacy else None
    for k in ("obs_resolution", "control_hz"):
        if have.get(k) is not None and list(np.atleast_1d(have[k])) != list(np.atleast_1d(want[k])):
            raise ValueError(f"{out}: its {writer.n_episodes} episodes have {k} {have[k]}, this collection would "
                             f"add {want[k]}; one store holds clouds of one camera and rate (use another --out, "
                             f"or --obs-width/--obs-height {have['obs_resolution']})")
    return want


#: accepted ranges of collect's counts and sizes (a camera of 0 or 100k pixels a side renders nothing useful)
COLLECT_LIMITS = {"episodes": (1, 1_000_000), "workers": (1, 256), "n_points": (1, 1 << 20),
                  "width": (8, 8192), "height": (8, 8192), "obs_width": (8, 8192), "obs_height": (8, 8192),
                  "image_height": (8, 8192), "max_attempts": (1, 10_000_000),
                  # seeds feed numpy's generators, which take no negative seed
                  "seed": (0, (1 << 31) - 1), "instance": (0, (1 << 31) - 1)}


def check_collect_counts(**values) -> None:
    """Refuse a count or size outside :data:`COLLECT_LIMITS` (``UsageError`` naming the option) before a
    store, a scene or a worker exists. ``None`` (an option left to its default) passes."""
    from afford_studio.errors import UsageError

    for name, v in values.items():
        if v is None:
            continue
        lo, hi = COLLECT_LIMITS[name]
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            raise UsageError(f"--{name.replace('_', '-')}", f"must be an integer in [{lo}, {hi}], got {v!r}")


def _collect_spec(task: str, split: str, level: str, seed: int, n_points: int, width: int, height: int,
                  category: str | None, instance: int | None, obs_width: int, obs_height: int, fast: bool,
                  store_images: bool, image_height: int) -> CollectSpec:
    """The collection's ``CollectSpec`` from checked, canonical arguments (names normalized, level known)."""
    from afford_studio.assets.splits import normalize_split, normalize_task
    from afford_studio.sim.tasks import LEVEL_ALIASES, LEVELS

    task = normalize_task(task)
    split = normalize_split(split, extra=True)
    level = LEVEL_ALIASES.get(level, level)
    if level not in LEVELS:
        from afford_studio.errors import UnknownName

        raise UnknownName("--level", f"unknown level {level!r}; choose one of {tuple(LEVELS)}")
    return CollectSpec(task, split, level, int(seed), int(n_points), int(width), int(height), category,
                       None if instance is None else int(instance), int(obs_width), int(obs_height), bool(fast),
                       int(image_height) if store_images else None)


def _open_writer(out: str, spec: CollectSpec, store_images: bool):
    """The store's ``ReplayWriter`` (created or resumed) and the attributes every episode of ``spec`` carries;
    a store whose per-step images or observation settings differ from ``spec``'s is refused."""
    from afford_studio.data.recorder import image_size
    from afford_studio.data.replay import ReplayWriter

    attrs = spec.store_attrs()
    # fps / camera_resolution are the names Diffusion Policy / LeRobot tools read: the control rate and the
    # camera that made the clouds (the same values as control_hz / obs_resolution of store_attrs).
    writer = ReplayWriter(out, n_points=spec.n_points,
                          image_hw=image_size(spec.image_height, (spec.height, spec.width)) if store_images else None,
                          settings={"fps": attrs["control_hz"], "camera_resolution": attrs["obs_resolution"]})
    if writer.image_hw is not None and not store_images:
        raise ValueError(f"{out} stores per-step images {writer.image_hw}: resume it with --store-images "
                         f"--image-height {writer.image_hw[0]}")
    return writer, check_store_attrs(out, writer, spec)


class _Tally:
    """The running count of one collection: stores each finished attempt (a demo, or a failure record) and
    keeps the progress bar's numbers."""

    def __init__(self, writer, key: dict, store_attrs: dict, bar, have: int):
        self.writer, self.key, self.store_attrs, self.bar = writer, key, store_attrs, bar
        self.have, self.new, self.fails, self.finished = have, 0, 0, 0

    def __call__(self, attempt, status, payload) -> None:
        self.finished += 1
        if status == "ok":
            payload.info.update(self.key)
            payload.info.update(self.store_attrs)
            if self.writer.n_episodes == 0 or self.writer.root.attrs.get("obs_resolution") is None:
                self.writer.root.attrs.update(self.store_attrs)
            self.writer.append(payload)
            self.have += 1
            self.new += 1
            self.bar.update(1)
        else:
            self.writer.record_failure({**payload, **self.key, "attempt": int(attempt)})
            self.fails += 1
        tried = self.new + self.fails
        self.bar.set_postfix(success=f"{self.new}/{tried}", rate=f"{self.new / max(tried, 1):.0%}")


def _run_attempts(spec: CollectSpec, tally: _Tally, episodes: int, max_attempts: int, done: set, workers: int,
                  stop_after: int | None) -> None:
    """Run attempts 0, 1, ... (skipping those already ``done``) until ``episodes`` demos are stored, attempts run
    out, or ``stop_after`` attempts finished: in this process, or over a spawn pool of ``workers``."""
    next_attempt = 0
    if workers <= 1:
        while tally.have < episodes and next_attempt < max_attempts:
            if stop_after is not None and tally.finished >= stop_after:
                break
            a = next_attempt
            next_attempt += 1
            if a in done:
                continue
            tally(*_worker((spec, a)))
        return
    ctx = mp.get_context("spawn")
    with ctx.Pool(workers) as pool:
        while tally.have < episodes and next_attempt < max_attempts:
            if stop_after is not None and tally.finished >= stop_after:
                break
            batch = []
            want = episodes - tally.have
            while len(batch) < max(want, workers) and next_attempt < max_attempts:
                if next_attempt not in done:
                    batch.append(next_attempt)
                next_attempt += 1
            for res in pool.imap_unordered(_worker, [(spec, a) for a in batch]):
                tally(*res)
                if stop_after is not None and tally.finished >= stop_after:
                    pool.terminate()
                    break


def collect_demos(task: str, split: str, episodes: int, level: str, out: str, seed: int = 0, workers: int = 1,
                  n_points: int = 1024, width: int = 640, height: int = 480, max_attempts: int | None = None,
                  progress: bool = True, stop_after: int | None = None, category: str | None = None,
                  instance: int | None = None, obs_width: int = 320, obs_height: int = 240, fast: bool = True,
                  store_images: bool = False, image_height: int = 84) -> dict:
    """Collect until ``out`` holds ``episodes`` successful demos of this collection (or attempts run out).

    Returns a summary: stored, new, attempts, failures, success_rate, seconds. ``stop_after`` ends the
    call after that many new attempts finish (for tests of resuming). ``category``/``instance`` restrict the
    collection to one object (the paper's object-specific training). ``obs_width``/``obs_height``: the
    observation camera; ``fast=False`` runs the reference path (for the benchmark). ``store_images``: also
    store per-step ``img`` / ``depth`` frames ``image_height`` rows high (a new store only)."""
    from tqdm import tqdm

    check_collect_counts(episodes=episodes, workers=workers, n_points=n_points, width=width, height=height,
                         obs_width=obs_width, obs_height=obs_height, image_height=image_height if store_images else None,
                         max_attempts=max_attempts, seed=seed, instance=instance)
    spec = _collect_spec(task, split, level, seed, n_points, width, height, category, instance, obs_width, obs_height,
                         fast, store_images, image_height)
    spec_entries(spec)  # builds (and caches) the objects before workers start; unknown objects fail here
    writer, store_attrs = _open_writer(out, spec, store_images)
    key = {"task": spec.task, "split": spec.split, "level": spec.level, "collect_seed": int(seed)}
    if category is not None or instance is not None:
        key["object"] = f"{category or '*'}-{'*' if instance is None else int(instance)}"
    mine = [e for e in writer.root.attrs.get("episodes", [])[: writer.n_episodes] if all(e.get(k) == v for k, v in key.items())]
    done = writer.attempts_done(**key)
    max_attempts = max_attempts if max_attempts is not None else max(3 * episodes, episodes + 10)
    t0 = time.time()
    bar = tqdm(total=episodes, initial=min(len(mine), episodes), desc=f"{spec.task}/{spec.split}/{spec.level}",
               unit="demo", disable=not progress, dynamic_ncols=True)
    tally = _Tally(writer, key, store_attrs, bar, len(mine))
    try:
        _run_attempts(spec, tally, episodes, max_attempts, done, workers, stop_after)
    finally:
        bar.close()
    tried = tally.new + tally.fails
    return {"out": str(out), "stored": writer.n_episodes, "collection_episodes": tally.have, "new": tally.new,
            "failures": tally.fails, "attempts": tried, "success_rate": tally.new / max(tried, 1),
            "seconds": time.time() - t0}


def collect(task: str, split: str = "train", episodes: int = 10, level: str = "easy", out: str = "runs/demos.zarr",
            seed: int = 0, workers: int = 1, n_points: int = 1024, width: int = 640, height: int = 480,
            max_attempts: int | None = None, category: str | None = None, instance: int | None = None,
            obs_width: int = 320, obs_height: int = 240, store_images: bool = False, image_height: int = 84) -> None:
    """Collect scripted-expert demos (point clouds, states, actions, affordances) into a zarr store.

    Resumes an interrupted run on the same --out without duplicating episodes; failed demos are
    discarded and counted.

    Args:
        task: a registered task (OpenDoor, PullDrawer, ...: afford_studio/tasks).
        split: train (= seen_instance), unseen_instance, unseen_category, extra_train (the extended
            protocol's added training objects: OpenDoor's 5 flap cabinets), scaled_train (the scaled protocol's
            further 69 OpenDoor instances, about 20 a training category) or family_train (the families
            protocol's: OpenDoor's 25 wide-door and 25 low-flap cabinets of the families' training seeds).
        episodes: successful demos wanted in --out for this (task, split, level, seed).
        level: noise level: easy, median or hard.
        out: the zarr store (created or appended to).
        seed: collection seed; attempt i uses noise seed seed*1000003+i.
        workers: worker processes (multiprocessing spawn context).
        n_points: points per cloud after farthest point sampling.
        width: capture camera (first frame, scene stored per episode) width (pixels).
        height: capture camera height (pixels).
        max_attempts: give up after this many attempts (default max(3*episodes, episodes+10)).
        category: only this object category (object-specific training; with --instance).
        instance: only this instance seed of the category.
        obs_width: observation camera (point clouds) width (pixels).
        obs_height: observation camera height (pixels).
        store_images: also store per-step RGB (img, T x h x w x 3 uint8) and depth frames (a new store only).
        image_height: rows of the stored frames (width follows the camera's aspect; 84 -> 84 x 112).
    """
    from afford_studio.errors import AffordStudioError, UsageError

    try:
        s = collect_demos(task, split, episodes, level, out, seed, workers, n_points, width, height, max_attempts,
                          category=category, instance=instance, obs_width=obs_width, obs_height=obs_height,
                          store_images=store_images, image_height=image_height)
    except ValueError as exc:  # a refused input (task, split, level, object, a store of another camera): one line
        if isinstance(exc, AffordStudioError):
            raise
        raise UsageError(str(exc)) from None
    print(f"{s['out']}: {s['collection_episodes']} demos of this collection ({s['stored']} in the store); "
          f"this run: {s['new']} new, {s['failures']} failed, success rate {s['success_rate']:.1%}, {s['seconds']:.0f} s")
    if s["new"] == 0 and s["collection_episodes"] < episodes:  # asked for demos, recorded none: a failed run
        print(f"collect: no demonstration was recorded ({s['failures']} attempts failed)", file=sys.stderr)
        raise SystemExit(1)
