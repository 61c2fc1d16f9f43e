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


@dataclass
class ChunkPrediction:
    """The policy's chunk at one chunk start of a stored episode, beside the recorded actions of its steps.

    ``predicted`` / ``error`` / ``tcp`` are per kind ("unguided", and "guided" for a policy with guidance,
    drawn from the same noise); ``tcp`` and ``recorded_tcp`` (forward kinematics of the joint targets) only
    for stores with our widths (a robot model says what the numbers are)."""

    start: int  # the episode step the chunk starts at
    steps: np.ndarray  # (k,) the episode steps its rows target
    recorded: np.ndarray  # (k, A) the recorded actions of those steps
    predicted: dict  # kind -> (k, A)
    error: dict  # kind -> mean L2 distance of the chunk's rows to the recorded actions
    guidance_active: bool  # guidance changed the guided sample somewhere in its horizon
    active_rows: np.ndarray | None  # (k,) bool: rows of the guided chunk guidance acted on (None: no guidance)
    tcp: dict | None = None  # kind -> (k, 3)
    recorded_tcp: np.ndarray | None = None  # (k, 3)


@dataclass
class EpisodePredictions:
    """``predict_episode``'s result: every chunk start of one episode."""

    episode: int
    start: int  # the episode's first frame in the store (global index)
    kinds: tuple[str, ...]
    chunks: list[ChunkPrediction]
    n_action: int

    def chunk_at(self, step: int) -> ChunkPrediction | None:
        """The chunk whose steps hold episode step ``step`` (the last one starting at or before it)."""
        at = [c for c in self.chunks if c.start <= step]
        return at[-1] if at else None


class EpisodePredictor:
    """Checks that a policy fits a replay store (widths, clouds, the affordance it needs: ``DatasetError``
    otherwise, before anything runs) and predicts its chunks on the store's episodes (``chunk``)."""

    def __init__(self, policy, layout, seed: int = 0):
        import dataclasses

        from afford_studio.errors import DatasetError

        cfg = policy.cfg
        self.policy, self.seed, self.layout = policy, int(seed), layout
        self.n_obs, self.n_action = int(cfg.n_obs), int(cfg.n_action)
        S, A = layout.shapes["state"][1], layout.shapes["action"][1]
        if (S, A) != (cfg.state_dim, cfg.action_dim):
            raise DatasetError(layout.path, f"holds state {S} / action {A} wide data; the policy was trained on "
                                            f"{cfg.state_dim} / {cfg.action_dim}")
        if "point_cloud" not in layout.shapes:
            raise DatasetError(layout.path, "has no data/point_cloud for the policy to see")
        if layout.shapes["point_cloud"][1] < cfg.input_points:
            raise DatasetError(layout.path, f"clouds have {layout.shapes['point_cloud'][1]} points, the policy "
                                            f"needs {cfg.input_points}")
        g = cfg.default_guidance()
        self.guided = g if g is not None and g.enabled else None
        self.plain = dataclasses.replace(g, enabled=False) if self.guided is not None else g
        self.needs_affordance = bool(cfg.use_contact or cfg.use_traj or self.guided is not None
                                     or getattr(cfg, "frame", "world") != "world")
        if self.needs_affordance and not {"contact", "trajectory"} <= set(layout.shapes):
            raise DatasetError(layout.path, f"has no data/contact and data/trajectory, which the {cfg.variant} "
                                            "policy (or its guidance) needs")
        self.kinds = ("unguided", "guided") if self.guided is not None else ("unguided",)
        self.root = layout.root

    def chunk(self, s: int, i: int, state, action, pc, panda=None) -> ChunkPrediction:
        """The chunk at step ``i`` of the episode starting at global frame ``s`` (``state`` / ``action`` /
        ``pc`` its arrays): the policy sees the ``n_obs`` frames up to ``i`` (edge-padded at the start); the
        guided and unguided chunk share the seed ``seed + s + i``."""
        import torch

        L = len(action)
        idx = np.clip(np.arange(i - self.n_obs + 1, i + 1), 0, L - 1)
        n = self.policy.cfg.input_points
        obs = {"point_cloud": torch.as_tensor(np.asarray(pc[idx, :n, :3], np.float32))[None],
               "state": torch.as_tensor(np.asarray(state[idx], np.float32))[None]}
        aff = None
        if self.needs_affordance:
            aff = {"contact": torch.as_tensor(np.asarray(self.root["data/contact"][s], np.float32))[None],
                   "trajectory": torch.as_tensor(np.asarray(self.root["data/trajectory"][s], np.float32))[None]}
        runs = {"unguided": self.plain}
        if self.guided is not None:
            runs["guided"] = self.guided
        steps = np.arange(i, min(i + self.n_action, L))
        rec = np.asarray(action[steps], np.float64)
        predicted, error, tcp = {}, {}, {} if panda is not None else None
        active, rows = False, None
        first = self.n_obs - 1  # the chunk's first row in the predicted horizon
        for kind, g in runs.items():
            with torch.no_grad():
                res = self.policy.predict(obs, aff, guidance=g, seed=self.seed + s + i, return_trace=kind == "guided")
            chunk = res.action[0, : len(steps)].detach().cpu().numpy().astype(np.float64)  # (k, A)
            predicted[kind] = chunk
            error[kind] = float(np.linalg.norm(chunk - rec, axis=1).mean())
            if panda is not None:
                tcp[kind] = np.stack([panda.fk_pos(a) for a in chunk])
            if kind == "guided":
                tr = res.trace
                if tr is not None:
                    acted = tr.active[:, 0] & tr.guided.bool()[:, None]  # (S, T) rows acted on, guided iterations
                    active = bool(acted.any())
                    rows = acted.any(0).numpy()[first: first + len(steps)].astype(bool)
                else:
                    rows = np.zeros(len(steps), bool)
        rec_tcp = np.stack([panda.fk_pos(a) for a in rec]) if panda is not None else None
        return ChunkPrediction(start=int(i), steps=steps, recorded=rec, predicted=predicted, error=error,
                               guidance_active=active, active_rows=rows, tcp=tcp, recorded_tcp=rec_tcp)

    def episode(self, e: int, s: int, state, action, pc, panda=None, progress=None) -> EpisodePredictions:
        """Every chunk start of episode ``e`` (frames ``s`` ..): ``progress(fraction, text)`` after each."""
        L = len(action)
        starts = list(range(0, L, self.n_action))
        chunks = []
        for n, i in enumerate(starts):
            chunks.append(self.chunk(s, i, state, action, pc, panda))
            if progress is not None:
                progress((n + 1) / len(starts), f"episode {e}: chunk {n + 1}/{len(starts)}")
        return EpisodePredictions(episode=int(e), start=int(s), kinds=self.kinds, chunks=chunks, n_action=self.n_action)


def predict_episode(policy, store, episode: int, seed: int = 0, progress=None) -> EpisodePredictions:
    """A policy's predicted chunks against a stored episode's recorded actions, at every chunk start (the
    predictions view of ``dataset view --policy`` and of the studio's Demos tab). ``store``: a replay store's
    path or its ``StoreLayout``; a store or episode the policy cannot run on raises ``DatasetError``."""
    from afford_studio.data.layout import StoreLayout, choose_episodes, inspect_store

    layout = store if isinstance(store, StoreLayout) else inspect_store(store)
    e = choose_episodes(layout, [int(episode)], default=1)[0]
    predictor = EpisodePredictor(policy, layout, seed)
    s, t = int(layout.starts()[e]), int(layout.ends[e])
    panda = None
    if layout.ours:
        from afford_studio.robot.panda import Panda

        panda = Panda()
    return predictor.episode(e, s, layout.read("state", s, t).astype(np.float64),
                             layout.read("action", s, t).astype(np.float64), layout.read("point_cloud", s, t),
                             panda, progress)
