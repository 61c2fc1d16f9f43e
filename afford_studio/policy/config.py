"""Configuration dataclasses of the policy layer: the network/training config, the guidance config (how a
sample is steered while it is drawn) and the execution config (how a drawn sample becomes joint targets).

Two presets of :class:`PolicyConfig` exist (:func:`preset`):

``paper``  the AffordDP paper table (docs/method.md, section 5): 4096 points, horizon 16, 2 observation steps,
           8 action steps, U-Net 512/1024/2048, step embedding 128, kernel 5, 8 groups, batch 128,
           4000 epochs, epsilon prediction, 500 train timesteps (squaredcos_cap_v2), 10 DDIM steps, AdamW lr 1e-4 wd 1e-6
           betas (0.95, 0.999), cosine schedule with 500 warm-up steps, EMA power 0.75 max 0.9999, no
           gradient clipping (as in the DP3 code the release builds on). ~263 M parameters; GPU only.

``cpu``    sized for one task on 2 shared CPU cores (numbers measured on this machine, AMD EPYC):
           256 points (a prefix of the collector's 512-point FPS clouds, itself FPS; ``n_points=512`` is
           DP3's MetaWorld setting at ~1.7x the training cost), horizon 16, n_obs 2, n_action 8 (the
           paper's layout), U-Net 96/192 (two levels), step embedding 64, kernel 5, 8 groups (3.7 M
           parameters; 64/128/256 has 6.2 M and costs ~1.5x the inference time: 51-61 ms vs 37-40 ms),
           **sample prediction** (DP3's choice; epsilon, the paper's, fitted 5x slower here, see
           ``PolicyConfig.prediction_type``), batch 64, 2000 optimizer steps, lr 1e-3 (10x the paper: the
           budget is ~25 epochs of 30 demos, not 4000; on a 2-demo set, 300 steps reached noise-MSE
           0.54 / 0.26 / 0.09 at lr 1e-4 / 3e-4 / 1e-3), 200 warm-up steps, gradient clipping 1.0,
           checkpoint every 500 steps.
           Training: ~0.4 s per step with 1 thread on a quiet machine (~15 min for 2000 steps; 2 threads
           collapse under load: use ``--threads 1`` on a shared machine). Batch-1 inference (encoding + 10
           DDIM steps): 40-48 ms CPU time, guided 1.1-1.2x (see ``bench-policy``).

Either preset takes ``recipe="dp3"`` (``train --recipe dp3``): DP3's diffusion recipe (Ze et al. 2024, the
``dp3.yaml`` of its release) on top of the preset's sizes and optimizer: 100 training timesteps instead of
500, sample prediction, and the point cloud min-max normalized per axis to [-1, 1] by a normalizer fitted on
the training clouds (DP3's ``LinearNormalizer`` "limits" mode; ours otherwise feeds raw world coordinates).
It is the faithful DP3 baseline when used with ``variant="dp3"`` (:data:`DP3_RECIPE`).

The variant selects which conditions enter the network:

``afforddp``      point cloud + state + contact point + trajectory, guidance on by default at inference
``contact_traj``  the same network, guidance off by default (the paper's "+ trajectory" ablation)
``contact``       point cloud + state + contact point (the "contact only" ablation)
``dp3``           point cloud + state (the DP3 baseline; affordance inputs are ignored)
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Literal

from afford_studio.policy.variants import network_of
from afford_studio.robot.state import ACTION_DIM, DEFAULT_REACH, REACH_MODES, STATE_DIM

Variant = Literal["afforddp", "contact", "contact_traj", "dp3"]
VARIANTS: tuple[str, ...] = ("afforddp", "contact", "contact_traj", "dp3")
Recipe = Literal["default", "dp3"]
RECIPES: tuple[str, ...] = ("default", "dp3")
DP3_RECIPE: dict[str, Any] = {"train_timesteps": 100, "prediction_type": "sample", "normalize_point_cloud": True}
"""The fields in which DP3's training recipe differs from ours (DP3 release: ``noise_scheduler.num_train_timesteps:
100``, ``prediction_type: sample``, and its dataset normalizer fits ``point_cloud`` in "limits" mode)."""


@dataclass(frozen=True)
class ExecutionConfig:
    """How ``AffordancePolicy.predict`` turns a finished sample into the chunk's joint targets: the settings
    that act after sampling, apart from the guidance that shapes the sample (``GuidanceConfig``)."""

    reach: str = DEFAULT_REACH
    """TCP-action policies: what the IK that turns the sampled TCP targets into joint targets gives up when a
    target cannot be reached exactly (``robot.state.REACH_MODES``): "position_first" (the default) keeps the
    position of a closing or holding target blocked by a joint limit and lets the orientation give, "pose"
    keeps the full-pose solve (``joints_from_tcp_actions``)."""
    path_progress: float = 0.0
    """Path-action policies only (``path_up``): metres per control step. While the handle is held (the
    fingers stopped on something, ``HOLD_WIDTHS``), each closed-gripper row h steps after now is advanced
    along tau to at least s_now + h x path_progress, s_now the arc length of the TCP's projection; 0 = off.
    It breaks the held-still attractor: a policy that keeps predicting the closing phase's targets."""

    def __post_init__(self) -> None:
        if self.reach not in REACH_MODES:
            raise ValueError(f"ExecutionConfig.reach must be one of {REACH_MODES}, got {self.reach!r}")
        if not (isinstance(self.path_progress, (int, float)) and math.isfinite(self.path_progress)
                and 0.0 <= self.path_progress <= 0.05):
            raise ValueError(f"ExecutionConfig.path_progress must be in [0, 0.05] metres per step, got {self.path_progress}")


@dataclass
class GuidanceConfig:
    """Adaptive affordance guidance (docs/method.md, section 6) applied inside eta=1 DDIM sampling.

    Passing any ``GuidanceConfig`` to ``AffordancePolicy.predict`` switches the sampler to the stochastic
    (eta = 1) DDIM / DSG form; with ``enabled=False`` (or when no horizon step lies within ``theta``) the
    update is exactly the plain eta = 1 DDIM step with the same random draws, so "guided" and "unguided"
    runs with one seed differ only where guidance acted. ``predict(guidance=None)`` instead runs the
    deterministic eta = 0 DDIM of Diffusion Policy / DP3.
    """

    enabled: bool = True
    theta: float = 0.05
    """Gate radius in metres: a horizon step contributes ||p_ee - c|| to L_g only if that norm is < theta
    (the paper's gate; the release stores 0.15 and 0.05 but never gates)."""
    rate: float = 0.5
    """g, the mix between the stochastic DDIM offset (0) and the guidance direction (1); release 0.5."""
    every: int = 1
    """Apply guidance on every ``every``-th DDIM iteration (counted from ``first_step``)."""
    first_step: int = 0
    """First DDIM iteration index (0 = the noisiest step) at which guidance may act."""
    last_step: int | None = None
    """Guidance acts on iterations ``first_step <= i < last_step`` (None = through the end)."""
    n_mode: Literal["TD", "D"] = "D"
    """Radius r = sqrt(n) sigma_k and the norms of the DSG step taken per horizon row with n = 9 ("D": the
    paper's "n = action dimensions" and the release's radius) or over the whole (horizon x 9) sample per
    batch item ("TD": DSG's choice). Neither is the release's exact update: it normalizes the gradient by one
    norm over the whole (batch x horizon x 9) tensor and only the mixed step per row. The gated gradient is sparse (a few rows), and in "TD" the whole sample's
    noise radius sqrt(T D) sigma is then spent on those rows, a much larger push than in "D"."""
    grad_through: Literal["x0", "network"] = "x0"
    """"x0": gradient of L_g through a0_hat with eps held fixed (release, cheap); "network": through the
    U-Net as well (DSG; one extra forward+backward on guided iterations)."""
    horizon_start: int = 0
    """First horizon index whose TCP position may enter L_g."""
    horizon_stop: int | None = None
    """Horizon indices ``horizon_start <= h < horizon_stop`` may enter L_g (None = to the end)."""
    open_gripper_only: bool = False
    """Extension (not in the paper): only gate in steps whose predicted finger opening (sum of the two
    finger joints) is above ``open_width``, i.e. approach steps, so post-grasp steps are not pulled back."""
    open_width: float = 0.06
    trajectory: bool = False
    """Extension (not in the paper), post-contact trajectory guidance: horizon steps whose predicted finger
    opening is below ``open_width`` (the gripper closed, i.e. holding the part) and whose predicted TCP lies
    within ``traj_theta`` of the transferred trajectory tau (the polyline through its waypoints, world frame)
    also enter L_g with their distance to that polyline, so after the grasp the sample is pulled onto the
    transferred path (rebuilt about the target's own hinge) rather than the arc the network learnt."""
    traj_theta: float = 0.05
    """Gate radius in metres of the trajectory term: a closed-gripper step contributes its distance to tau
    only if that distance is < traj_theta."""
    turn: bool = False
    """Extension (not in the paper), post-contact turn guidance: while the part is held, the gripper should
    turn about the vertical as tau's tangent turns (a door turns its handle by exactly the turn of the handle's
    path). Steps in the trajectory term's gate (closed gripper, within ``traj_theta`` of tau), with the chunk's
    first step in it too, add ``turn_weight`` x |(psi_h - psi_0) - (phi_h - phi_0)|: psi the heading of the
    predicted approach axis, phi that of tau's tangent at the step's projection on tau. TCP-action policies
    only (the rotation is read from the action)."""
    turn_project: bool = False
    """Extension: after sampling, turn each held row's rotation about the vertical by minus its turn error
    (``guidance.project_turn``), a hard version of ``turn`` (TCP-action policies)."""
    turn_weight: float = 0.1
    """Metres per radian: the turn term's weight against the position terms (0.3 rad counts as 3 cm)."""
    def validate(self, horizon: int, n_inference_steps: int) -> None:
        if not (math.isfinite(self.traj_theta) and self.traj_theta > 0):
            raise ValueError(f"GuidanceConfig.traj_theta must be a finite number > 0 (metres), got {self.traj_theta}")
        if not (math.isfinite(self.turn_weight) and self.turn_weight > 0):
            raise ValueError(f"GuidanceConfig.turn_weight must be a finite number > 0, got {self.turn_weight}")
        if (self.trajectory or self.turn) and not (math.isfinite(self.open_width) and self.open_width > 0):
            raise ValueError("GuidanceConfig.open_width must be a finite number > 0 (metres) for trajectory "
                             f"guidance, got {self.open_width}")
        if self.theta < 0:
            raise ValueError(f"GuidanceConfig.theta must be >= 0, got {self.theta}")
        if not 0.0 <= self.rate <= 1.0:
            raise ValueError(f"GuidanceConfig.rate must be in [0, 1], got {self.rate}")
        if self.every < 1:
            raise ValueError(f"GuidanceConfig.every must be >= 1, got {self.every}")
        if self.n_mode not in ("TD", "D"):
            raise ValueError(f"GuidanceConfig.n_mode must be 'TD' or 'D', got {self.n_mode!r}")
        if self.grad_through not in ("x0", "network"):
            raise ValueError(f"GuidanceConfig.grad_through must be 'x0' or 'network', got {self.grad_through!r}")
        stop = horizon if self.horizon_stop is None else self.horizon_stop
        if not 0 <= self.horizon_start < stop <= horizon:
            raise ValueError(f"guidance horizon range [{self.horizon_start}, {stop}) outside [0, {horizon})")
        last = n_inference_steps if self.last_step is None else self.last_step
        if not 0 <= self.first_step <= last:
            raise ValueError(f"guidance step range [{self.first_step}, {last}) is invalid")

    def applies_at(self, i: int, n_inference_steps: int) -> bool:
        """Whether guidance may act at DDIM iteration ``i`` (0 = first, noisiest)."""
        last = n_inference_steps if self.last_step is None else self.last_step
        return self.enabled and self.first_step <= i < last and (i - self.first_step) % self.every == 0


@dataclass
class PolicyConfig:
    """Everything that defines a policy network and its training run (saved with every checkpoint)."""

    variant: Variant = "afforddp"
    # ---- observation / action layout
    n_points: int = 256
    horizon: int = 16
    n_obs: int = 2
    n_action: int = 8
    action_dim: int = ACTION_DIM
    state_dim: int = STATE_DIM
    traj_len: int = 8
    # (width, height) of the camera that rendered the training clouds (the dataset's obs_resolution attr);
    # None = a config written before it was recorded: 640x480, the only camera then
    obs_resolution: tuple[int, int] | None = None
    # ---- where the policy looks from and what it commands (``afford_studio.policy.layout``)
    frame: Literal["world", "contact", "aligned"] = "world"
    """"world" (the paper): world coordinates; "contact": cloud, TCP and trajectory relative to the contact
    point c, and a state without the arm joints (``layout.CONTACT_STATE_DIM``); "aligned": the contact frame
    turned onto the trajectory (x its first direction, y where it bends: ``layout.aligned_rotation``)."""
    action_space: Literal["joint", "tcp", "path"] = "joint"
    """"joint" (the paper): absolute joint targets; "tcp": TCP targets (position, 6D rotation, finger width;
    relative to c in the contact frame), turned into joint targets by IK inside ``predict``; "path" (aligned
    frame only): TCP targets in coordinates along the transferred trajectory (``policy/path.py``)."""
    crop_radius: float | None = None
    """Metres: the cloud is cut to the ball of this radius around c (contact frame only); None = whole cloud."""
    world_cues: str = ""
    """Aligned frame only: "up" appends the world's up axis in the frame to the state, "up+base" also the
    robot base's offset from c in it (``layout.WORLD_CUES_DIM``; ``train --layout aligned_up / aligned_world``)."""
    handle_roll: bool = False
    """Contact frame only: turn the frame a quarter about the pull when the detected handle bar stands upright
    (``layout.handle_roll_rotation``), so a vertical bar is seen as the level bars of the training drawers.
    An inference choice: a policy trained without it can run with it (``eval --handle-roll on``)."""
    scene_points: int | None = None
    """Points per scene cloud the policy receives before its crop (the training store's clouds); None =
    ``n_points`` (no crop). The runner renders this many."""
    # ---- encoders
    point_feat: int = 64
    state_feat: int = 64
    contact_feat: int = 64
    traj_feat: int = 64
    traj_heads: int = 4
    traj_layers: int = 4
    traj_dropout: float = 0.1
    traj_positions: Literal["sinusoidal", "learned"] = "sinusoidal"
    # ---- U-Net
    down_dims: tuple[int, ...] = (96, 192)
    step_embed_dim: int = 64
    kernel_size: int = 5
    n_groups: int = 8
    # ---- diffusion
    train_timesteps: int = 500
    inference_steps: int = 10
    beta_schedule: str = "squaredcos_cap_v2"
    clip_sample: bool = True
    prediction_type: Literal["epsilon", "sample"] = "sample"
    """What the U-Net predicts: the noise (the paper, Diffusion Policy; the ``paper`` preset) or the clean
    action sequence (DP3's default; the ``cpu`` preset: on 30 PullDrawer demos, 800 steps reached a 2.0 cm
    mean open-loop TCP error against 11 cm for epsilon, and epsilon needed 2500 steps for 2.8 cm). Both give
    the DDIM mean and the a0_hat that guidance differentiates."""
    # ---- normalization
    normalize_affordance: bool = False
    """Release quirk: the affordance went into the network in raw world coordinates (like the point
    cloud, which is never normalized). True: min-max normalize contact and trajectory with one shared
    per-axis (x, y, z) range fitted over all contact and trajectory points."""
    normalize_point_cloud: bool = False
    """DP3's recipe: min-max normalize the point cloud per axis (x, y, z) to [-1, 1] with a range fitted on
    all training points before the encoder. False (ours, the release's): raw world coordinates."""
    # ---- optimization
    lr: float = 1e-3
    weight_decay: float = 1e-6
    betas: tuple[float, float] = (0.95, 0.999)
    batch_size: int = 64
    epochs: int | None = None
    """Total epochs; used only when ``max_steps`` is None (the paper counts epochs)."""
    max_steps: int | None = 2000
    """Total optimizer steps (takes precedence over ``epochs``)."""
    warmup_steps: int = 200
    ema_power: float = 0.75
    ema_inv_gamma: float = 1.0
    ema_min: float = 0.0
    ema_max: float = 0.9999
    grad_clip: float | None = 1.0
    checkpoint_every: int = 500
    keep_checkpoints: int = 2
    seed: int = 0

    # ------------------------------------------------------------------ derived
    @property
    def use_contact(self) -> bool:
        return network_of(self.variant) in ("contact", "contact_traj")

    @property
    def use_traj(self) -> bool:
        return network_of(self.variant) == "contact_traj"

    @property
    def net_action_dim(self) -> int:
        """Width of the actions the network predicts (9 joint targets, or 10 for a TCP action)."""
        from afford_studio.policy.layout import Layout

        return Layout.of(self).action_dim

    @property
    def net_state_dim(self) -> int:
        """Width of the state the network sees (16; 9 in the contact frame, 11 in the aligned frame)."""
        from afford_studio.policy.layout import Layout

        return Layout.of(self).state_dim

    @property
    def input_points(self) -> int:
        """Points per observed cloud the policy takes (and the runner renders): ``scene_points`` when it crops."""
        return int(self.scene_points) if self.crop_radius is not None and self.scene_points else int(self.n_points)

    @property
    def obs_feat_dim(self) -> int:
        """Feature width of one observation step (256 for afforddp with the default widths)."""
        return (
            self.point_feat
            + self.state_feat
            + (self.contact_feat if self.use_contact else 0)
            + (self.traj_feat if self.use_traj else 0)
        )

    @property
    def global_cond_dim(self) -> int:
        return self.obs_feat_dim * self.n_obs

    def default_guidance(self) -> GuidanceConfig | None:
        """The guidance this variant is evaluated with (``variants.default_guidance``): on for ``afforddp``,
        disabled on the same eta = 1 sampler for ``contact_traj`` (the paired "+ trajectory" row), None (eta = 0
        DDIM) otherwise."""
        from afford_studio.policy.variants import default_guidance

        mode = default_guidance(self.variant)
        return GuidanceConfig() if mode == "on" else GuidanceConfig(enabled=False) if mode == "off" else None

    def total_steps(self, batches_per_epoch: int) -> int:
        if self.max_steps is not None:
            return int(self.max_steps)
        if self.epochs is None:
            raise ValueError("PolicyConfig needs max_steps or epochs")
        return int(self.epochs) * max(1, batches_per_epoch)

    def validate(self) -> None:
        import math

        def whole(name: str, lo: int, hi: int, optional: bool = False) -> None:
            v = getattr(self, name)
            if optional and v is None:
                return
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {v!r}")

        def real(name: str, lo: float, hi: float, lo_open: bool = False) -> None:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or \
                    not (lo < v if lo_open else lo <= v) or v > hi:
                raise ValueError(f"{name} must be a finite number in {'(' if lo_open else '['}{lo:g}, {hi:g}], "
                                 f"got {v!r}")

        # counts and rates first: a zero batch, NaN learning rate or a billion points is refused here, before a
        # network, a dataset or a run folder is touched
        whole("batch_size", 1, 1 << 20)
        whole("n_points", 1, 1 << 20)
        whole("scene_points", 1, 1 << 22, optional=True)
        whole("max_steps", 1, 1 << 40, optional=True)
        whole("epochs", 1, 1 << 30, optional=True)
        whole("checkpoint_every", 1, 1 << 40)
        whole("warmup_steps", 0, 1 << 40)
        real("lr", 0.0, 10.0, lo_open=True)
        real("weight_decay", 0.0, 10.0)
        if self.grad_clip is not None:
            real("grad_clip", 0.0, 1e6, lo_open=True)
        if self.variant not in VARIANTS:
            raise ValueError(f"unknown policy variant {self.variant!r}; choose one of {VARIANTS}")
        if (self.state_dim, self.action_dim) != (STATE_DIM, ACTION_DIM):
            # another robot's store (e.g. DP3's state 9 / action 4): nothing here knows its joints, so only
            # the plain dp3 variant in the world frame with its own actions can learn from it
            if self.variant != "dp3" or self.frame != "world" or self.action_space != "joint":
                raise ValueError(f"state {self.state_dim} / action {self.action_dim} wide data (not the Panda's "
                                 f"{STATE_DIM} / {ACTION_DIM}) trains only the dp3 variant in the world frame with "
                                 f"joint actions (got variant {self.variant!r}, frame {self.frame!r}, action space "
                                 f"{self.action_space!r})")
            if self.state_dim < 1 or self.action_dim < 1:
                raise ValueError(f"state_dim and action_dim must be >= 1, got {self.state_dim}, {self.action_dim}")
        if self.n_obs < 1 or self.n_action < 1 or self.n_obs - 1 + self.n_action > self.horizon:
            raise ValueError(
                f"need n_obs - 1 + n_action <= horizon, got n_obs={self.n_obs} n_action={self.n_action} "
                f"horizon={self.horizon}"
            )
        factor = 2 ** (len(self.down_dims) - 1)
        if self.horizon % factor:
            raise ValueError(f"horizon {self.horizon} must be divisible by {factor} for down_dims {self.down_dims}")
        for d in self.down_dims:
            if d % self.n_groups:
                raise ValueError(f"U-Net width {d} not divisible by n_groups {self.n_groups}")
        if self.traj_feat % self.traj_heads:
            raise ValueError(f"traj_feat {self.traj_feat} not divisible by traj_heads {self.traj_heads}")
        if self.step_embed_dim % 2:
            raise ValueError("step_embed_dim must be even")
        if not 1 <= self.inference_steps <= self.train_timesteps:
            raise ValueError("need 1 <= inference_steps <= train_timesteps")
        from afford_studio.policy.layout import ACTION_SPACES, FRAMES, WORLD_CUES_DIM

        if self.frame not in FRAMES:
            raise ValueError(f"frame must be one of {tuple(FRAMES)}, got {self.frame!r}")
        if self.action_space not in ACTION_SPACES:
            raise ValueError(f"action_space must be one of {tuple(ACTION_SPACES)}, got {self.action_space!r}")
        view = FRAMES[self.frame]
        if ACTION_SPACES[self.action_space].needs_traj and self.frame != "aligned":
            raise ValueError(f"action_space={self.action_space!r} reads actions along the trajectory in the aligned "
                             f"frame; got frame={self.frame!r}")
        if view.relative and not self.use_contact:
            raise ValueError(f"frame={self.frame!r} needs a contact point: variant {self.variant!r} has none")
        if view.needs_traj and not self.use_traj:
            raise ValueError(f"frame={self.frame!r} needs a trajectory: variant {self.variant!r} has none")
        if self.world_cues not in WORLD_CUES_DIM:
            raise ValueError(f"world_cues must be one of {tuple(WORLD_CUES_DIM)}, got {self.world_cues!r}")
        if self.world_cues and not view.takes_cues:
            raise ValueError(f"world_cues needs frame='aligned', got {self.frame!r}")
        if self.handle_roll and self.frame != "contact":
            raise ValueError(f"handle_roll needs frame='contact', got {self.frame!r}")
        if self.crop_radius is not None and (not view.relative or not self.crop_radius > 0):
            raise ValueError(f"crop_radius needs a contact-centred frame and a radius > 0, got {self.crop_radius!r}")
        if self.scene_points is not None and self.scene_points < self.n_points:
            raise ValueError(f"scene_points ({self.scene_points}) < n_points ({self.n_points})")
        if self.prediction_type not in ("epsilon", "sample"):
            raise ValueError(f"prediction_type must be 'epsilon' or 'sample', got {self.prediction_type!r}")

    # ------------------------------------------------------------------ (de)serialization
    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["down_dims"] = list(self.down_dims)
        d["betas"] = list(self.betas)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "PolicyConfig":
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown PolicyConfig fields {sorted(unknown)}")
        d = dict(d)
        d.setdefault("prediction_type", "epsilon")  # checkpoints written before the field existed
        if "down_dims" in d:
            d["down_dims"] = tuple(int(x) for x in d["down_dims"])
        if "betas" in d:
            d["betas"] = tuple(float(x) for x in d["betas"])
        if d.get("obs_resolution") is not None:
            d["obs_resolution"] = tuple(int(x) for x in d["obs_resolution"])
        cfg = cls(**d)
        cfg.validate()
        return cfg

    def replace(self, **kw: Any) -> "PolicyConfig":
        cfg = dataclasses.replace(self, **kw)
        cfg.validate()
        return cfg


def preset(name: Literal["cpu", "paper"], variant: Variant = "afforddp", recipe: Recipe = "default",
           layout: str = "paper", **overrides: Any) -> PolicyConfig:
    """A named preset (see the module docstring) with ``variant``, the diffusion ``recipe`` ("dp3":
    :data:`DP3_RECIPE`), the observation / action ``layout`` (a name of ``policy.layouts.LAYOUTS``: "paper",
    "centric", ...) and any field overrides applied (overrides win over the recipe and the layout)."""
    from afford_studio.policy.layouts import get_layout

    named = get_layout(layout)
    if recipe not in RECIPES:
        raise ValueError(f"unknown recipe {recipe!r}; choose one of {RECIPES}")
    if name == "cpu":
        cfg = PolicyConfig(variant=variant)
    elif name == "paper":
        cfg = PolicyConfig(
            variant=variant,
            n_points=4096,
            horizon=16,
            n_obs=2,
            n_action=8,
            down_dims=(512, 1024, 2048),
            step_embed_dim=128,
            batch_size=128,
            epochs=4000,
            max_steps=None,
            warmup_steps=500,
            lr=1e-4,
            grad_clip=None,
            prediction_type="epsilon",
            checkpoint_every=5000,
        )
    else:
        raise ValueError(f"unknown preset {name!r}; choose 'cpu' or 'paper'")
    if recipe == "dp3":
        cfg = cfg.replace(**DP3_RECIPE)
    cfg = dataclasses.replace(cfg, **named.overrides())
    return cfg.replace(**overrides)


def tiny_config(variant: Variant = "afforddp", **overrides: Any) -> PolicyConfig:
    """A very small config for unit tests and smoke runs (seconds on a CPU)."""
    base = dict(
        variant=variant,
        n_points=64,
        horizon=8,
        n_obs=2,
        n_action=4,
        point_feat=32,
        state_feat=32,
        contact_feat=32,
        traj_feat=32,
        traj_heads=4,
        traj_layers=1,
        down_dims=(32, 64),
        step_embed_dim=32,
        n_groups=8,
        batch_size=16,
        max_steps=200,
        warmup_steps=10,
        checkpoint_every=50,
    )
    base.update(overrides)
    cfg = PolicyConfig(**base)
    cfg.validate()
    return cfg

