"""Record one expert episode from a ``TaskEnv`` into an ``Episode`` (see ``afford_studio.data.replay``).

Per control step: the observation before the action (world-frame point cloud, 16-d state) and the
action (absolute joint targets, 9). Per episode: the ground-truth contact point ``c`` (on the handle's
outward face) and the post-contact trajectory ``tau``: the TCP path from the moment the gripper has
closed on the handle to the end, resampled uniformly by arc length to 8 points and shifted so that
waypoint 0 is ``c`` (the release's convention: waypoint 0 = contact), plus the first frame's RGB-D
scene with the object mask. With ``image_hw`` (``collect --store-images``) every step also renders one
RGB-D frame, kept at that small resolution (nearest-pixel resampling), for image-based readers (DP3's
Adroit / DexArt loaders, Diffusion Policy's image datasets read ``img`` / ``depth``).
"""

from __future__ import annotations

import numpy as np

from afford_studio.data.replay import N_TRAJ, Episode


def resample_path(path: np.ndarray, n: int = N_TRAJ) -> np.ndarray:
    """``n`` points spaced uniformly by arc length along a polyline (M, 3)."""
    path = np.asarray(path, dtype=np.float64)
    if len(path) == 1:
        return np.repeat(path, n, axis=0)
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] < 1e-9:
        return np.repeat(path[:1], n, axis=0)
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, path[:, k]) for k in range(3)], axis=1)


def demo_trajectory(tcp_path: np.ndarray, contact: np.ndarray, n: int = N_TRAJ) -> np.ndarray:
    """Post-contact TCP path resampled to ``n`` points with waypoint 0 moved onto ``contact``."""
    r = resample_path(tcp_path, n)
    return (r - r[0] + np.asarray(contact)).astype(np.float32)


def image_size(height: int, camera_hw: tuple[int, int]) -> tuple[int, int]:
    """(h, w) of the stored per-step frames: ``height`` rows, the camera's aspect ratio."""
    H, W = camera_hw
    return int(height), max(1, int(round(height * W / H)))


def downsample(img: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    """Nearest-pixel resample of (H, W, ...) to (h, w, ...): depth stays a measured value, not a blend."""
    H, W = img.shape[:2]
    rows = np.minimum(((np.arange(hw[0]) + 0.5) * H / hw[0]).astype(np.int64), H - 1)
    cols = np.minimum(((np.arange(hw[1]) + 0.5) * W / hw[1]).astype(np.int64), W - 1)
    return np.ascontiguousarray(img[rows][:, cols])


class EpisodeRecorder:
    """Collects the per-step rows of one expert episode (``on_step`` is the expert's callback).

    ``env`` + ``image_hw``: also render and keep a (h, w) RGB frame and depth map per step."""

    def __init__(self, env=None, image_hw: tuple[int, int] | None = None):
        if image_hw is not None and env is None:
            raise ValueError("per-step images need the env to render from")
        self.env, self.image_hw = env, image_hw
        self.point_cloud: list[np.ndarray] = []
        self.state: list[np.ndarray] = []
        self.action: list[np.ndarray] = []
        self.img: list[np.ndarray] = []  # (h, w, 3) uint8
        self.depth: list[np.ndarray] = []  # (h, w) float32

    def on_step(self, t: int, obs, action: np.ndarray) -> None:
        self.point_cloud.append(np.asarray(obs.point_cloud, dtype=np.float32))
        self.state.append(np.asarray(obs.state, dtype=np.float32))
        self.action.append(np.asarray(action, dtype=np.float32))
        if self.image_hw is not None:
            sc = self.env.capture(with_meta=False)
            self.img.append(downsample(np.asarray(sc.color, dtype=np.uint8), self.image_hw))
            self.depth.append(downsample(np.asarray(sc.depth, dtype=np.float32), self.image_hw))

    def finish(self, env, result, first_scene, info: dict) -> Episode:
        state = np.stack(self.state)
        contact = env.gt_contact().astype(np.float32)
        start = max(result.plan.pull_index, 0)
        final_tcp = env.panda.fk_pos(env.sim.qpos)[None]
        tcp_path = np.concatenate([state[start:, 9:12], final_tcp], axis=0)
        traj = demo_trajectory(tcp_path, contact)
        scene = {"color": first_scene.color, "depth": first_scene.depth, "mask": first_scene.mask, "K": first_scene.K,
                 "cam_to_world": first_scene.cam_to_world, "meta": {k: v for k, v in first_scene.meta.items()
                                                                    if k not in ("contact", "trajectory")}}
        imgs = (np.stack(self.img), np.stack(self.depth)) if self.image_hw is not None else (None, None)
        return Episode(point_cloud=np.stack(self.point_cloud), state=state, action=np.stack(self.action),
                       contact=contact, trajectory=traj, scene=scene, info=info, img=imgs[0], depth=imgs[1])
