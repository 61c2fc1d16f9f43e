"""Batch-1 inference latency of the policy: point encoding + DDIM sampling, unguided vs guided.

Modes (all include encoding the observation and every DDIM step; medians over ``repeats``, measured
interleaved so that load changes on a shared machine hit every mode alike):

``unguided``            ``predict(guidance=None)``: eta = 0 DDIM, what a policy without guidance runs
``unguided_eta1``       ``GuidanceConfig(enabled=False)``: the stochastic sampler guidance builds on
``guided``              guidance with every horizon step inside the gate on every step (worst case:
                        FK + Jacobian + the DSG update on all 9 steps with sigma > 0)
``guided_gate_only``    guidance on, nothing within theta (FK for the gate only)

Wall-clock medians are what a caller sees; on a shared machine they include waiting for the CPU, so
the process CPU time (``cpu_ms``) and the 1-minute load average are reported next to them.
The weights are untrained (latency does not depend on them); the action normalizer spans the Panda's
joint limits so the FK sees realistic joint values.
"""

from __future__ import annotations

import os
import platform
import statistics
import time

import numpy as np
import torch

from afford_studio.policy.config import GuidanceConfig, PolicyConfig, preset as make_preset
from afford_studio.policy.policy import AffordancePolicy
from afford_studio.robot.panda import READY_Q, Panda


def _cpu_name() -> str:
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def bench_setup(cfg: PolicyConfig, device: str = "cpu") -> tuple[AffordancePolicy, dict, dict]:
    """An untrained policy with a realistic normalizer, and one observation + affordance (batch 1).

    The paper layout's action normalizer spans the Panda's joint limits; the affordance-centric layouts
    (TCP actions through IK) fit theirs through ``fit_normalizer`` on joint configurations around the
    ready pose, so the IK inside ``predict`` solves for realistic targets. The cloud has the points the
    policy takes (``input_points``: the scene points a cropping layout cuts its ball from), around c."""
    pol = AffordancePolicy(cfg)
    panda = Panda()
    g = torch.Generator().manual_seed(0)
    tcp = panda.fk_pos(READY_Q)
    c = torch.tensor(tcp, dtype=torch.float32)[None] + torch.tensor([[0.25, 0.0, 0.0]])
    traj = c[:, None] + torch.linspace(0, 1, cfg.traj_len)[None, :, None] * torch.tensor([-0.15, 0.0, 0.0])
    if not pol.layout.actions.tcp_targets:
        lim = torch.tensor(np.stack([panda.lower, panda.upper]), dtype=torch.float32)  # (2, 9)
        pol.normalizer.fit("action", lim)
        st = torch.cat([lim, torch.tensor([[0.2, -0.4, 0.0, 0, 0, 0, 0], [0.8, 0.4, 0.8, 1, 1, 1, 1]])], dim=1)
        pol.normalizer.fit("state", st)
    else:
        from afford_studio.robot.state import robot_state

        rng = np.random.default_rng(0)
        Q = READY_Q + rng.uniform(-0.3, 0.3, (64, len(READY_Q))) * np.r_[np.ones(7), 0.0, 0.0]  # (64, 9)
        arrays = dict(action=torch.tensor(Q, dtype=torch.float32),
                      state=torch.tensor(np.stack([robot_state(q, panda) for q in Q])),
                      contact=c.expand(len(Q), 3), trajectory=traj.expand(len(Q), -1, -1))
        pol.fit_normalizer(arrays)
    pol.to(device).eval()
    n = cfg.input_points
    pc = c[:, None, None] + (torch.rand(1, cfg.n_obs, n, 3, generator=g) - 0.5) * torch.tensor([0.6, 0.8, 0.6])
    state = torch.tensor(np.concatenate([READY_Q, tcp, [1, 0, 0, 0]]), dtype=torch.float32).expand(1, cfg.n_obs, -1)
    return pol, dict(point_cloud=pc, state=state.clone()), dict(contact=c, trajectory=traj)


def run_bench(
    preset: str = "cpu",
    threads: int = 1,
    repeats: int = 20,
    device: str = "cpu",
    cfg: PolicyConfig | None = None,
    warmup: int = 3,
    layout: str = "paper",
) -> dict:
    """Time the modes of the module docstring for one ``layout`` (``policy.layout.LAYOUTS``; ignored when
    ``cfg`` is given); returns a JSON-able dict (times in milliseconds)."""
    torch.set_num_threads(threads)
    named = cfg is None
    if named:  # a cropping layout cuts its ball from the training store's 512-point clouds, as shipped
        cfg = make_preset(preset, layout=layout, **({"scene_points": 512} if layout != "paper" else {}))
    pol, obs, aff = bench_setup(cfg, device)
    modes = {
        "unguided": None,
        "unguided_eta1": GuidanceConfig(enabled=False),
        "guided": GuidanceConfig(theta=100.0),
        "guided_gate_only": GuidanceConfig(theta=0.0),
    }
    sync = torch.cuda.synchronize if device.startswith("cuda") else (lambda: None)

    def once(g) -> tuple[float, float]:
        sync()
        t, c = time.perf_counter(), time.process_time()
        pol.predict(obs, aff, guidance=g, seed=0)
        sync()
        return (time.perf_counter() - t) * 1e3, (time.process_time() - c) * 1e3

    def encode_once() -> float:
        sync()
        t = time.perf_counter()
        with torch.no_grad():
            pol.encode(obs, aff)
        sync()
        return (time.perf_counter() - t) * 1e3

    for _ in range(warmup):
        for g in modes.values():
            once(g)
    load0 = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    times: dict[str, list[float]] = {k: [] for k in modes}
    cpu: dict[str, list[float]] = {k: [] for k in modes}
    enc: list[float] = []
    for _ in range(repeats):
        for k, g in modes.items():
            wall, c = once(g)
            times[k].append(wall)
            cpu[k].append(c)
        enc.append(encode_once())
    load1 = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    med = {k: statistics.median(v) for k, v in times.items()}
    return {
        "unguided_ms": round(med["unguided"], 2),
        "unguided_eta1_ms": round(med["unguided_eta1"], 2),
        "guided_ms": round(med["guided"], 2),
        "guided_gate_only_ms": round(med["guided_gate_only"], 2),
        "encode_ms": round(statistics.median(enc), 2),
        "ratio": round(med["guided"] / med["unguided"], 3),
        "ratio_vs_eta1": round(med["guided"] / med["unguided_eta1"], 3),
        "min_ms": {k: round(min(v), 2) for k, v in times.items()},
        # process CPU time (all threads): with threads=1 this is the latency without competing load
        "cpu_ms": {k: round(statistics.median(v), 2) for k, v in cpu.items()},
        "inference_steps": cfg.inference_steps,
        "preset": preset,
        "layout": layout if named else None,
        "frame": cfg.frame,
        "action_space": cfg.action_space,
        "down_dims": list(cfg.down_dims),
        "n_points": cfg.n_points,
        "params_M": round(sum(p.numel() for p in pol.parameters()) / 1e6, 3),
        "threads": threads,
        "repeats": repeats,
        "device": device,
        "cpu": _cpu_name(),
        "loadavg_1min": [round(load0, 2), round(load1, 2)],
        "torch": torch.__version__,
    }
