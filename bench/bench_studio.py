"""Studio latency and traffic, server side, per action, driven over the websocket like a browser tab.

For each action (load scene, retrieve + transfer, correction by a cloud click, an image click and a gizmo drag,
draw samples, save the session, rollout start: cold and warm) it reports the server-side time (the tab's job time, ``TabContext.timings``) and the
number of scene messages the tab received for it; for a correction also the time to its preview (the contact
marker at the click and the trajectory moved onto it, drawn before parts + ICP are recomputed). Side by side, the bare pipeline cost of a click (ray pick
+ ``TransferPipeline.override``, no UI) as the lower bound. Goal: click-to-trajectory <= 300 ms server-side, the
preview and the recomputed transfer (``click_to_final``: preview + the correction job, which ends with the
recomputed transfer drawn).

``--modes fast full`` (the default) runs every correction click in each correction mode of the pipeline
(``CorrectionSettings``: "fast", the default, and "full", the first transfer's registration, i.e. the old
override), interleaved click by click on the same targets so both see the same load; each mode follows its own
chain of corrections (``TransferResult.branch``), so neither reuses the other's registrations. The machine's
load average is recorded before and after.

Samples (4 samples x 2 modes): the studio's Draw samples at the scene's first state and "Samples here" at a
rollout state, through the websocket (server time of the job); beside them, interleaved in the same run, the
sample path as the studio ran it before (observation recomputed per call, the two modes one after the other)
under torch's default thread count (what ``afford-studio serve`` used) and under one thread, and the path the
studio runs now (cached observation, the modes side by side on one torch thread each), called directly;
ratios old / new. ``--load 2`` starts two busy processes beside the server for the whole run (killed at the
end) to see the figures on loaded cores.

Run: .venv/bin/python bench/bench_studio.py [--workspace DIR] [--clicks 10] [--modes fast full] [--load 2]
     [--skip-corrections] [--samples-repeats 5] [--json OUT]
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


class _SkipRollout(Exception):
    pass




def _busy_processes(n: int) -> list:
    """``n`` processes that keep one core each busy (pure Python loops) until killed, or until the bench is gone
    (they check their parent every few million iterations)."""
    import subprocess

    loop = ("import os\np = os.getppid()\nwhile os.getppid() == p:\n    for _ in range(3_000_000):\n        pass\n")
    return [subprocess.Popen([sys.executable, "-c", loop]) for _ in range(n)]


def _compare_sample_paths(ctx, panel, repeats: int, default_threads: int) -> dict:
    """4 samples x 2 modes at the scene's first state, by the old path (observation recomputed with the
    policy's ``n_points``, modes one after the other) at torch's default thread count and at one thread, and
    by the studio's path now (cached observation, modes side by side), called directly and interleaved."""
    import torch

    from afford_studio.pipelines import observation_from_scene, predict_for_observation
    from web_panels import resources
    from web_panels.samples_panel import samples_view

    st = ctx.state
    tr, scene, g = st.transfer, st.scene, panel.guidance()
    policy = resources.policy(ctx.resources, st.session.task)
    n, seed = 4, 0

    def old():
        obs1 = observation_from_scene(scene, policy.cfg.n_points, policy.cfg.n_obs, seed=seed)
        out = predict_for_observation(policy, obs1, tr.c3d, tr.tau, n_samples=n, guidance=g, seed=seed)
        return samples_view(out.results, "scene start", tr.c3d, out.observation)

    def new():
        obs1 = panel.scene_observation(policy, scene, seed)
        futs = {m: ctx.resources.submit_compute(predict_for_observation, policy, obs1, tr.c3d, tr.tau, n, g, seed, (m,))
                for m in ("unguided", "guided")}
        res = {m: f.result().results[m] for m, f in futs.items()}
        return samples_view(res, "scene start", tr.c3d, obs1)

    variants = {f"old path, {default_threads} torch threads": (old, default_threads), "old path, 1 torch thread": (old, 1),
                "studio path now (1 thread per mode, modes side by side)": (new, 1)}
    times: dict[str, list[float]] = {k: [] for k in variants}
    keep = torch.get_num_threads()
    try:
        for _ in range(repeats):
            for name, (fn, threads) in variants.items():
                torch.set_num_threads(threads)
                t0 = time.perf_counter()
                fn()
                times[name].append(time.perf_counter() - t0)
    finally:
        torch.set_num_threads(keep)
    med = {k: float(np.median(v)) for k, v in times.items()}
    now = med["studio path now (1 thread per mode, modes side by side)"]
    return {"n_samples": n, "repeats": repeats, "median_s": med, "all_s": times,
            "ratio_old_vs_now": {k: v / now for k, v in med.items()}, "loadavg": list(os.getloadavg())}


def _parse_args() -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workspace", default=None, help="a prepared workspace (default: a fresh temporary one)")
    ap.add_argument("--clicks", type=int, default=10)
    ap.add_argument("--json", default=None)
    ap.add_argument("--modes", nargs="+", default=["fast", "full"], choices=["fast", "full"],
                    help="correction modes to time side by side (interleaved per click)")
    ap.add_argument("--skip-rollout", action="store_true", help="stop after the corrections, samples and save")
    ap.add_argument("--skip-corrections", action="store_true", help="no correction clicks (samples, save, rollout)")
    ap.add_argument("--samples-repeats", type=int, default=3, help="repeats of each sample-path variant")
    ap.add_argument("--load", type=int, default=0, help="busy processes to run beside the server (e.g. 2)")
    return ap.parse_args()


def _corrections(args, action, b, ctx, cid, scene, obj, origin, rng, out: dict):
    """The correction clicks (cloud, image, gizmo; every mode interleaved, each on its own chain of corrections
    from the first transfer) and the bare pipeline's click latency (ray pick + ``override``, no UI: the lower
    bound). Returns the first mode's last transfer."""
    from afford_studio.perception.pointcloud import ray_pick
    from afford_studio.affordance.pipeline import CorrectionSettings
    from web_panels import resources

    pipe = resources.pipeline(ctx.resources)
    default_corr = pipe.correction
    first = ctx.state.transfer
    chains = {m: first.branch() for m in args.modes}  # one chain of corrections per mode

    def correct(name, start_for):
        """One click in every mode, interleaved; ``start_for(prev)`` sends the click."""
        for m in args.modes:
            ctx.state.transfer = prev = chains[m]
            pipe.correction = CorrectionSettings.of(m, default_corr)
            action(f"{name} [{m}]", "Correct contact", lambda: start_for(prev),
                   lambda: ctx.state.transfer is not prev, timeout=60)
            chains[m] = ctx.state.transfer
            out["actions"][f"{name} [{m}]"][-1]["registration"] = ctx.state.transfer.info.get("registration")

    n_clicks = 0 if args.skip_corrections else args.clicks
    for i in range(n_clicks):
        target = obj[rng.integers(len(obj))]
        correct("correction (cloud click)", lambda prev: b.click_scene(origin, target - origin))
    part = np.argwhere(np.asarray(first.part_mask))
    view = ctx.view
    cam = np.asarray(ctx.client.camera.position)
    for i in range(n_clicks):
        v, u = part[rng.integers(len(part))]
        aim = view.pixel_point(u, v)
        correct("correction (image click)", lambda prev, aim=aim: b.click_node("/image/plane", cid, cam, aim - cam))
    for i in range(0 if args.skip_corrections else 3):
        correct("correction (gizmo drag)",
                lambda prev: b.drag_gizmo("/gizmo", cid, np.asarray(prev.c3d) + [0.0, 0.0, 0.02]))
    pipe.correction = default_corr
    # the bare pipeline: ray pick + override, no UI (lower bound of the click latency), each mode on its own
    # chain from the first transfer, interleaved
    pts = scene.point_cloud()
    lat: dict[str, list[float]] = {m: [] for m in args.modes}
    bare = {m: first.branch() for m in args.modes}
    for _ in range(n_clicks):
        target = obj[rng.integers(len(obj))]
        c = pts[ray_pick(pts, origin, target - origin)]
        for m in args.modes:
            t = time.perf_counter()
            bare[m] = pipe.override(bare[m], contact=c, correction=m)
            lat[m].append(time.perf_counter() - t)
    out["pipeline_click_ms"] = {m: {"median": 1e3 * float(np.median(v)), "p90": 1e3 * float(np.percentile(v, 90))}
                                for m, v in lat.items() if v}
    return chains[args.modes[0]]


def _rollout_starts(b, ctx, rp, out: dict) -> None:
    """Two scripted-expert rollouts (cold: the process's first renderer; warm), stopped after 6 live frames:
    click to the first live frame, the episode's phase timings, scene messages, live frame rate."""
    from tests.viser_client import wait_until

    b.set_value(rp.controller, "scripted expert (oracle)")
    wait_until(lambda: rp.controller.value.startswith("scripted"))
    for run in ("cold", "warm"):  # the first rollout of the process builds the renderer
        ctx.state.rollout = None
        rp.first_frame_s, rp.live_frames = None, 0
        n0 = b.scene_messages()
        t0 = time.perf_counter()
        b.click(rp.run_button)
        wait_until(lambda: getattr(rp, "first_frame_s", None) is not None, timeout=300, what="first live frame")
        first = time.perf_counter() - t0
        wait_until(lambda: getattr(rp, "live_frames", 0) >= 6, timeout=300, what="live frames")
        frames_t = time.perf_counter() - t0
        rp._stop = True
        wait_until(lambda: ctx.state.rollout is not None, timeout=300, what="rollout end")
        ep = getattr(ctx.state.rollout, "timings", None) or {}
        out["actions"].setdefault("rollout start", []).append(
            {"run": run, "server_s": rp.first_frame_s, "click_to_first_frame_s": first,
             "episode_timings_s": {k: round(float(v), 3) for k, v in ep.items()},  # where a start's time goes
             "scene_messages_first_6_frames": b.scene_messages() - n0,
             "live_fps": 5 / max(frames_t - first, 1e-9) if frames_t > first else None})


def _summarize(out: dict, args) -> None:
    """Per-action medians / maxima into ``out["summary"]``, fast vs full ratios, and the printed digest."""
    summary = {}
    for name, recs in out["actions"].items():
        s = [r["server_s"] for r in recs if r.get("server_s") is not None]
        draw = [sum(r.get("draw_ms", {}).values()) for r in recs]
        pv = [r["preview_s"] for r in recs if r.get("preview_s") is not None]
        summary[name] = {"n": len(recs), "server_ms_median": 1e3 * float(np.median(s)) if s else None,
                         "preview_ms_median": 1e3 * float(np.median(pv)) if pv else None,
                         "preview_ms_max": 1e3 * float(np.max(pv)) if pv else None,
                         "click_to_final_ms_median": 1e3 * float(np.median([r["click_to_final_s"] for r in recs]))
                         if all("click_to_final_s" in r for r in recs) else None,
                         "server_ms_max": 1e3 * float(np.max(s)) if s else None,
                         "redraw_ms_median": float(np.median(draw)) if draw else None,
                         "scene_messages_median": float(np.median([r.get("scene_messages", r.get("scene_messages_first_6_frames", 0))
                                                                  for r in recs]))}
    out["summary"] = summary
    corr = out["actions"].get(f"correction (cloud click) [{args.modes[0]}]", [{}])[-1]
    for name in list(summary):  # fast / full side by side
        if name.endswith("[fast]") and name.replace("[fast]", "[full]") in summary:
            f, o = summary[name], summary[name.replace("[fast]", "[full]")]
            if f["click_to_final_ms_median"] and o["click_to_final_ms_median"]:
                f["click_to_final_ratio_fast_vs_full"] = f["click_to_final_ms_median"] / o["click_to_final_ms_median"]
    print(json.dumps({"summary": summary, "pipeline_click_ms": out.get("pipeline_click_ms"),
                      "sample_paths": out.get("sample_paths"), "busy_processes": args.load,
                      "loadavg": [out["loadavg_start"], out.get("loadavg_after_corrections"), out["loadavg_end"]],
                      "one_correction": {k: corr.get(k) for k in ("message_types", "draw_ms", "transfer_stage_ms")},
                      "rollout_start": out["actions"].get("rollout start")}, indent=1))


def _timed_action(b, ctx, out: dict, name: str, key: str, start, done, timeout: float = 300) -> dict:
    """Run one studio action (``start()``, then wait for ``done()`` and the tab's timing ``key``) and record its
    server time, preview time, redraw time and scene messages under ``out["actions"][name]``."""
    from tests.viser_client import settle, wait_until

    n0 = b.scene_messages()
    c0 = dict(b.counts)
    ctx.view.draw_s.clear()
    ctx.timings.pop(key, None)
    ctx.timings.pop("Contact preview", None)
    start()
    wait_until(lambda: done() and key in ctx.timings, timeout=timeout, what=name)
    settle(b)
    types = {k: v - c0.get(k, 0) for k, v in b.counts.items() if v - c0.get(k, 0)}
    rec = {"server_s": ctx.timings.get(key), "preview_s": ctx.timings.get("Contact preview"), "scene_messages": b.scene_messages() - n0, "message_types": types,
           "draw_ms": {k: round(1e3 * v, 2) for k, v in ctx.view.draw_s.items()},
           "transfer_stage_ms": {k: round(1e3 * v, 1) for k, v in getattr(ctx.state.transfer, "timings", {}).items()}
           if key in ("Correct contact", "Transfer") else {}}
    if rec["preview_s"] is not None and rec["server_s"] is not None:  # click -> recomputed trajectory drawn
        rec["click_to_final_s"] = rec["preview_s"] + rec["server_s"]
    out["actions"].setdefault(name, []).append(rec)
    return rec


def main() -> None:
    args = _parse_args()
    import torch

    default_threads = torch.get_num_threads()  # what a plain `afford-studio serve` ran with before
    busy = _busy_processes(args.load)
    from afford_studio.workspace import prepare_workspace
    from tests.viser_client import FakeBrowser, settle, wait_until
    from web_panels.app import Studio
    from web_panels.context import StudioConfig

    root = Path(args.workspace) if args.workspace else Path(tempfile.mkdtemp(prefix="afford-bench-"))
    ws = prepare_workspace(root, progress=False, demo_episodes=0)  # no demonstrations: nothing here times them
    st = Studio(StudioConfig(port=0, workspace=root, autosave_s=3600))
    b = FakeBrowser(st.server.get_port())
    out: dict = {"workspace": str(root), "clicks": args.clicks, "modes": args.modes, "actions": {},
                 "loadavg_start": list(os.getloadavg()), "cpus": os.cpu_count(), "busy_processes": args.load,
                 "torch_threads_default": default_threads}
    try:
        cid = wait_until(lambda: sorted(st.tabs), what="tab")[0]
        ctx = st.wait_for_tab(cid)
        p = st.panels[cid]
        settle(b)

        action = functools.partial(_timed_action, b, ctx, out)
        rel = str(ws.demo_scene.relative_to(root))
        b.set_value(p["scene"].path, rel)
        wait_until(lambda: p["scene"].path.value == rel)
        action("load", "Load scene", lambda: b.click(p["scene"].load_button), lambda: ctx.state.scene is not None)
        for _ in range(2):  # first (models load) and warm
            ctx.state.transfer = None
            action("retrieve", "Transfer", lambda: b.click(p["memory"].retrieve_button), lambda: ctx.state.transfer is not None)
        scene = ctx.state.scene
        obj = scene.point_cloud(scene.mask > 0)
        origin = scene.cam_to_world[:3, 3]
        rng = np.random.default_rng(0)
        ctx.state.transfer = _corrections(args, action, b, ctx, cid, scene, obj, origin, rng, out)
        if (root / "checkpoints" / "OpenDoor").exists():
            for _ in range(max(2, args.samples_repeats)):
                ctx.state.samples_view = None
                action("samples", "Sampling", lambda: b.click(p["samples"].draw_button),
                       lambda: ctx.state.samples_view is not None or ctx.errors, timeout=300)
            out["sample_paths"] = _compare_sample_paths(ctx, p["samples"], args.samples_repeats, default_threads)
        sp = p["session"]
        name = f"bench-{time.strftime('%Y%m%d-%H%M%S')}"  # a new name: the second save is over this tab's own file
        b.set_value(sp.name, name)
        wait_until(lambda: sp.name.value == name)
        for _ in range(2):
            action("save", "Save session", lambda: b.click(sp.save_button), lambda: True, timeout=60)
        out["loadavg_after_corrections"] = list(os.getloadavg())
        if args.skip_rollout:
            raise _SkipRollout
        rp = p["rollout"]
        _rollout_starts(b, ctx, rp, out)
        # samples at a state of the (stopped) expert rollout: "Samples here" at its last recorded chunk
        if (root / "checkpoints" / "OpenDoor").exists() and rp.observations():
            for _ in range(max(2, args.samples_repeats)):
                ctx.state.samples_view = None
                action("samples here (rollout state)", "Sampling", lambda: b.click(rp.here_button),
                       lambda: ctx.state.samples_view is not None or ctx.errors, timeout=300)
    except _SkipRollout:
        pass
    finally:
        b.close()
        st.stop()
        for proc in busy:
            proc.kill()
            proc.wait()
    out["loadavg_end"] = list(os.getloadavg())

    _summarize(out, args)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1, default=float))


if __name__ == "__main__":
    main()
