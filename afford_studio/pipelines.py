"""Job-level pipeline calls shared by the CLI, the benchmarks and the studio (no UI code here).

``predict_for_scene``: policy samples for a static RGB-D scene + affordance, with and without guidance;
``predict_for_observation``: the same for a rollout's observation at one of its chunks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from afford_studio.perception.rgbd import RGBDScene
from afford_studio.robot.panda import READY_Q
from afford_studio.robot.state import robot_state


@dataclass
class SceneSamples:
    """Policy samples drawn for one scene: a PredictResult per mode ("unguided", "guided")."""

    results: dict  # mode -> PredictResult (with trace)
    observation: dict  # point_cloud (1, n_obs, N, 3), state (1, n_obs, STATE_DIM)
    affordance: dict  # contact (1, 3), trajectory (1, 8, 3)


def observation_from_scene(scene: RGBDScene, n_points: int, n_obs: int, qpos=None, seed: int = 0) -> dict:
    """The policy's observation of a single frame repeated over ``n_obs`` steps: workspace-cropped, FPS
    point cloud (world) and the state (``afford_studio.robot.state``: 9 joints, TCP position, TCP quaternion)."""
    from afford_studio.sim.tasks import crop_and_sample

    q = np.asarray(qpos if qpos is not None else scene.meta.get("robot_qpos", READY_Q), dtype=np.float64)
    state = robot_state(q)
    pc = crop_and_sample(scene.point_cloud(), n_points, np.random.default_rng(seed))
    return {"point_cloud": np.repeat(pc[None, None], n_obs, axis=1), "state": np.repeat(state[None, None], n_obs, axis=1)}


def predict_for_scene(policy, scene: RGBDScene, contact: np.ndarray, trajectory: np.ndarray, n_samples: int = 4,
                      guidance=None, seed: int = 0, modes: tuple[str, ...] = ("unguided", "guided"),
                      handle_axis: np.ndarray | None = None) -> SceneSamples:
    """Draw ``n_samples`` action sequences per mode with identical seeds, returning every intermediate step.

    "unguided" uses the same eta = 1 sampler with guidance disabled, so the two differ only where guidance acted.
    ``handle_axis``: the detected handle bar's axis (``TransferResult.handle_axis()``), for a policy with the
    handle roll (as the rollout gives it)."""
    obs1 = observation_from_scene(scene, policy.cfg.input_points, policy.cfg.n_obs, seed=seed)  # the policy crops its own view
    return predict_for_observation(policy, obs1, contact, trajectory, n_samples, guidance, seed, modes, handle_axis)


def observation_from_history(history: list) -> dict:
    """The policy's observation from a rollout's observation history (``sim.tasks.Observation``s, oldest
    first, as a controller receives them): point_cloud (1, n_obs, N, 3), state (1, n_obs, STATE_DIM)."""
    return {"point_cloud": np.stack([np.asarray(o.point_cloud, np.float32) for o in history])[None],
            "state": np.stack([np.asarray(o.state, np.float32) for o in history])[None]}


def predict_for_observation(policy, obs1: dict, contact: np.ndarray, trajectory: np.ndarray, n_samples: int = 4,
                            guidance=None, seed: int = 0, modes: tuple[str, ...] = ("unguided", "guided"),
                            handle_axis: np.ndarray | None = None) -> SceneSamples:
    """``predict_for_scene`` for a ready observation ``obs1`` (point_cloud (1, n_obs, N, 3), state (1, n_obs, S)):
    e.g. what a rollout's controller saw at one of its chunks (``observation_from_history``)."""
    import dataclasses

    import torch

    from afford_studio.policy.config import GuidanceConfig

    cfg = policy.cfg
    pc, stt = np.asarray(obs1["point_cloud"]), np.asarray(obs1["state"])
    if pc.ndim != 4 or pc.shape[:2] != (1, cfg.n_obs) or pc.shape[-1] != 3 or stt.shape[:2] != (1, cfg.n_obs):
        raise ValueError(f"observation of shape point_cloud {pc.shape}, state {stt.shape} does not fit the policy "
                         f"(n_obs {cfg.n_obs}, N points, 3)")
    obs = {k: np.repeat(v, n_samples, axis=0) for k, v in obs1.items()}
    aff = {"contact": np.repeat(np.asarray(contact, np.float32)[None], n_samples, 0),
           "trajectory": np.repeat(np.asarray(trajectory, np.float32)[None], n_samples, 0)}
    if handle_axis is not None:
        aff["handle_axis"] = np.repeat(np.asarray(handle_axis, np.float32).reshape(1, 3), n_samples, 0)
    g = guidance or GuidanceConfig()
    out = {}
    for mode in modes:
        gm = dataclasses.replace(g, enabled=(mode == "guided"))
        out[mode] = policy.predict(obs, aff, guidance=gm, generator=torch.Generator().manual_seed(seed), return_trace=True)
    return SceneSamples(results=out, observation=obs1, affordance=aff)
