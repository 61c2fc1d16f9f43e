"""Demo throughput (demos per minute, render / physics / FPS / planning time per step) and expert success
rates per noise level.

Run:
  .venv/bin/python bench/bench_demos.py timing  [--task PullDrawer] [--episodes 3] [--n-points 1024] [--width 640 --height 480]
  .venv/bin/python bench/bench_demos.py success [--task OpenDoor] [--split train] [--levels easy median hard] [--per-object 10]
  add --json OUT to either. Numbers only; nothing is asserted (the machines are shared and noisy).

``timing`` records full demos as ``collect`` does (a rendered point cloud every control step).
``success`` runs the expert physics-only (its actions do not depend on rendering) and counts task
successes per level, which is what decides which demos ``collect`` keeps.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from afford_studio.assets.splits import TASKS


def timing(args) -> dict:
    from afford_studio.assets.splits import task_splits
    from afford_studio.data.recorder import EpisodeRecorder
    from afford_studio.demos.expert import ScriptedExpert
    from afford_studio.sim.scene import CameraConfig, SimConfig
    from afford_studio.sim.tasks import TaskEnv, crop_and_sample

    entries = task_splits(args.task, args.split)
    cfg = SimConfig(render="on", camera=CameraConfig(width=args.width, height=args.height))
    t_build = time.perf_counter()
    env = TaskEnv(args.task, entries[0], args.level, seed=0, sim_config=cfg, n_points=args.n_points)
    env.reset(seed=0)
    env.capture()  # first frame (shader compile) is not counted below
    build_s = time.perf_counter() - t_build
    expert = ScriptedExpert()
    tot = {"render": 0.0, "fps": 0.0, "physics": 0.0, "plan": 0.0, "steps": 0, "episode_s": [], "ok": 0}
    t_all = time.perf_counter()
    for ep in range(args.episodes):
        t_ep = time.perf_counter()
        env.reset(seed=ep)
        env.capture()
        t = time.perf_counter()
        plan = expert.plan(env)
        tot["plan"] += time.perf_counter() - t
        rec = EpisodeRecorder()
        for a in plan.actions:
            t = time.perf_counter()
            pts = env.world_points()
            t2 = time.perf_counter()
            pc = crop_and_sample(pts, args.n_points, env.rng)
            t3 = time.perf_counter()
            obs = env.observe(with_points=False)
            obs.point_cloud = pc
            rec.on_step(0, obs, a)
            t4 = time.perf_counter()
            env.step(a)
            t5 = time.perf_counter()
            tot["render"] += t2 - t
            tot["fps"] += t3 - t2
            tot["physics"] += t5 - t4
            tot["steps"] += 1
        tot["ok"] += int(env.success())
        tot["episode_s"].append(time.perf_counter() - t_ep)
    wall = time.perf_counter() - t_all
    n = max(tot["steps"], 1)
    return {
        "task": args.task, "episodes": args.episodes, "successes": tot["ok"], "n_points": args.n_points,
        "image": f"{args.width}x{args.height}", "scene_build_and_first_frame_s": build_s,
        "demos_per_min": 60.0 * args.episodes / wall, "steps_per_episode": n / args.episodes,
        "render_ms_per_step": 1e3 * tot["render"] / n, "fps_ms_per_step": 1e3 * tot["fps"] / n,
        "physics_ms_per_step": 1e3 * tot["physics"] / n, "plan_s_per_episode": tot["plan"] / args.episodes,
        "episode_s_mean": float(np.mean(tot["episode_s"])),
    }


def success(args) -> dict:
    from afford_studio.assets.splits import task_splits
    from afford_studio.demos.expert import run_expert
    from afford_studio.sim.scene import SimConfig
    from afford_studio.sim.tasks import TaskEnv

    out = {}
    for task in args.tasks:
        entries = task_splits(task, args.split)
        for level in args.levels:
            rows, t0 = {}, time.perf_counter()
            for e in entries:
                env = TaskEnv(task, e, level, seed=0, sim_config=SimConfig(render="off"))
                ok = 0
                for ep in range(args.per_object):
                    ok += int(run_expert(env, reset_seed=1000 + ep).success)
                rows[e.object_id] = ok / args.per_object
                env.close()
            rate = float(np.mean(list(rows.values())))
            out[f"{task}/{args.split}/{level}"] = {"success_rate": rate, "per_object": rows, "episodes": args.per_object * len(entries),
                                                  "seconds": time.perf_counter() - t0}
            print(f"{task:10s} {args.split:16s} {level:7s} {rate:6.1%}  " + " ".join(f"{k}={v:.0%}" for k, v in rows.items()), flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mode", choices=["timing", "success"])
    ap.add_argument("--task", default="PullDrawer")
    ap.add_argument("--tasks", nargs="+", default=list(TASKS))
    ap.add_argument("--split", default="train")
    ap.add_argument("--level", default="easy")
    ap.add_argument("--levels", nargs="+", default=["easy", "median", "hard"])
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--per-object", type=int, default=10)
    ap.add_argument("--n-points", type=int, default=1024)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    res = timing(args) if args.mode == "timing" else success(args)
    if args.mode == "timing":
        for k, v in res.items():
            print(f"{k:32s} {v:.3f}" if isinstance(v, float) else f"{k:32s} {v}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=1)


if __name__ == "__main__":
    main()
