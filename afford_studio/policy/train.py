"""The training loop: AdamW + cosine warm-up schedule + EMA + gradient clipping + resumable checkpoints.

Rerunning the same ``train_policy`` call on the same output directory continues from the last complete
checkpoint (``latest.json``), and the result is bit-identical to an uninterrupted run: the batch order is
a permutation drawn from ``(seed, epoch)``, and the noise, timesteps and dropout of step ``s`` are drawn
from generators seeded with ``(seed, s)``, so no RNG state has to be carried across the interruption
(the global RNG is forked per step and left untouched). Ctrl-C / SIGTERM saves a checkpoint first.
"""

from __future__ import annotations

import dataclasses

import math
import platform
import shutil
import signal
import threading
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import torch

from afford_studio.policy.checkpoint import (
    FORMAT,
    CheckpointError,
    atomic_save_safetensors,
    atomic_torch_save,
    atomic_write_bytes,
    atomic_write_json,
    check_state,
    config_from,
    load_state_checked,
    policy_metadata,
    read_json,
    read_safetensors,
    read_torch,
)
from afford_studio.policy.config import PolicyConfig
from afford_studio.data.dataset import WindowDataset
from afford_studio.policy.policy import AffordancePolicy
from afford_studio.seeds import EPOCH_SEED_OFFSET, train_step_seed

# Fields that may change between an interrupted run and its resumption (bookkeeping, not results;
# changing max_steps/epochs re-stretches the cosine schedule from the resumed step on).
RESUMABLE_CHANGES = {"max_steps", "epochs", "checkpoint_every", "keep_checkpoints",
                     "obs_resolution"}  # metadata read from the data (runs begun before it was recorded resume)


class EMA:
    """Exponential moving average of a model's state (Diffusion Policy's schedule).

    decay(step) = clamp(1 - (1 + step / inv_gamma) ** -power, min, max), with decay 0 for the first
    update (the EMA starts as a copy); floating parameters are averaged, buffers copied.
    """

    def __init__(self, model: torch.nn.Module, power: float, inv_gamma: float, min_value: float, max_value: float):
        self.power, self.inv_gamma, self.min_value, self.max_value = power, inv_gamma, min_value, max_value
        self.shadow = {k: v.detach().clone() for k, v in model.state_dict().items()}
        self.params = {k for k, v in model.named_parameters() if v.dtype.is_floating_point}
        self.step = 0

    def decay(self) -> float:
        s = self.step - 1
        if s <= 0:
            return 0.0
        return min(self.max_value, max(self.min_value, 1.0 - (1.0 + s / self.inv_gamma) ** -self.power))

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        self.step += 1
        d = self.decay()
        avg_s, avg_v = [], []
        for k, v in model.state_dict().items():
            if k in self.params:
                avg_s.append(self.shadow[k])
                avg_v.append(v.detach())
            else:
                self.shadow[k].copy_(v)
        # shadow <- d shadow + (1 - d) param, in one multi-tensor kernel
        torch._foreach_lerp_(avg_s, avg_v, 1.0 - d)


@dataclass
class TrainResult:
    """What a (possibly resumed) training run produced. An interrupted run (Ctrl-C, SIGTERM) saves its
    checkpoint and raises ``KeyboardInterrupt`` instead, so a result always describes a finished call."""

    out: Path
    step: int  # optimizer steps done in total
    total_steps: int
    losses: list[float] = field(default_factory=list)  # per step, from step 0
    resumed_from: int | None = None
    seconds: float = 0.0  # wall time of this call
    policy_path: Path | None = None

    @property
    def final_loss(self) -> float:
        return self.losses[-1] if self.losses else float("nan")


def cosine_with_warmup(optimizer: torch.optim.Optimizer, warmup: int, total: int) -> torch.optim.lr_scheduler.LambdaLR:
    """Linear warm-up to the base lr over ``warmup`` steps, then half a cosine to 0 at ``total``."""
    from diffusers.optimization import get_cosine_schedule_with_warmup

    return get_cosine_schedule_with_warmup(optimizer, num_warmup_steps=warmup, num_training_steps=max(total, 1))


def _epoch_perm(seed: int, epoch: int, n: int) -> torch.Tensor:
    return torch.randperm(n, generator=torch.Generator().manual_seed(train_step_seed(seed + EPOCH_SEED_OFFSET, epoch)))


LOSS_LABELS = {
    "epsilon": "noise MSE  ||eps - eps_pred||^2",
    "sample": "action MSE  ||a0 - a0_pred||^2 (normalized)",
}
"""What the training loss measures, by ``PolicyConfig.prediction_type`` (the y label of ``loss.png``)."""


def plot_losses(path: Path, losses: list[float], title: str = "", prediction_type: str = "epsilon") -> None:
    """Loss curve PNG (raw per-step loss and a moving average, log scale), written atomically. The y label
    says what the loss is: the noise MSE under epsilon prediction, the clean-action MSE under sample."""
    import io

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 4), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    if losses:
        t = torch.tensor(losses, dtype=torch.float64)
        ax.plot(range(len(losses)), losses, lw=0.5, alpha=0.35, color="tab:blue", label="loss")
        w = max(1, min(100, len(losses) // 20))
        if w > 1:
            sm = torch.nn.functional.avg_pool1d(t[None, None], w, stride=1).flatten().tolist()
            ax.plot(range(w - 1, len(losses)), sm, lw=1.5, color="tab:orange", label=f"mean of {w}")
        if min(losses) > 0:
            ax.set_yscale("log")
        ax.legend(loc="upper right")
    ax.set_xlabel("optimizer step")
    ax.set_ylabel(LOSS_LABELS.get(prediction_type, f"{prediction_type} MSE"))
    ax.set_title(title or "training loss")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    atomic_write_bytes(path, buf.getvalue())


@torch.no_grad()
def evaluate_loss(policy: AffordancePolicy, dataset: WindowDataset, repeats: int = 4, seed: int = 0,
                  batch_size: int = 256) -> float:
    """Mean diffusion MSE (noise or sample target, per the config) over every window of ``dataset`` with
    fixed draws (eval mode).

    The draws (noise, timesteps) depend only on ``seed``, so two models can be compared on equal terms.
    """
    was = policy.training
    policy.eval()
    gen = torch.Generator().manual_seed(seed)
    total, count = 0.0, 0
    try:
        for _ in range(repeats):
            for start in range(0, len(dataset), batch_size):
                idx = torch.arange(start, min(len(dataset), start + batch_size))
                total += float(policy.compute_loss(dataset.batch(idx), gen)) * len(idx)
                count += len(idx)
    finally:
        policy.train(was)
    return total / max(count, 1)


def _versions() -> dict[str, str]:
    import diffusers

    return {"torch": torch.__version__, "diffusers": diffusers.__version__, "python": platform.python_version()}


class _Trainer:
    def __init__(self, cfg: PolicyConfig, data: Path, out: Path, device: str, progress: bool,
                 splits: tuple[str, ...] | None = None):
        if cfg.obs_resolution is None:  # the checkpoint says which camera made its clouds (eval renders it)
            from afford_studio.data.collect import store_obs_resolution

            res = store_obs_resolution(data)
            cfg = dataclasses.replace(cfg, obs_resolution=res) if res else cfg
        if cfg.crop_radius is not None and cfg.scene_points is None:  # crop from the store's whole clouds
            cfg = cfg.replace(scene_points=_store_points(Path(data), cfg.n_points))
        self.cfg, self.data, self.out, self.device, self.progress = cfg, Path(data), Path(out), device, progress
        self.splits = None if splits is None else list(splits)
        self.ds = WindowDataset(self.data, cfg.horizon, cfg.n_obs, cfg.n_action, cfg.input_points,
                                episodes=None if splits is None else split_episodes_of(self.data, splits),
                                affordance=cfg.use_contact or cfg.use_traj or cfg.normalize_affordance)
        widths = (int(self.ds.arrays["state"].shape[1]), int(self.ds.arrays["action"].shape[1]))
        if widths != (cfg.state_dim, cfg.action_dim):
            from afford_studio.errors import DatasetError
            from afford_studio.robot.state import ACTION_DIM, STATE_DIM

            if (cfg.state_dim, cfg.action_dim) != (STATE_DIM, ACTION_DIM) or cfg.variant != "dp3":
                raise DatasetError(self.data, f"holds state {widths[0]} / action {widths[1]} wide data; the "
                                              f"{cfg.variant} policy needs {cfg.state_dim} / {cfg.action_dim}"
                                              + ("" if cfg.variant == "dp3" else
                                                 " (other robots' data trains the dp3 variant only)"))
            cfg = cfg.replace(state_dim=widths[0], action_dim=widths[1])  # another robot's store: its widths
            try:
                cfg.validate()
            except ValueError as exc:
                raise DatasetError(self.data, str(exc)) from None
            self.cfg = cfg
        self.bs = min(cfg.batch_size, len(self.ds))
        self.bpe = max(1, len(self.ds) // self.bs)  # drop the last incomplete batch
        self.total = cfg.total_steps(self.bpe)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(cfg.seed)  # weight initialization
            self.policy = AffordancePolicy(cfg)
        self.policy.fit_normalizer(self.ds.arrays)
        self.policy.to(device)
        # fused AdamW: 3-4x faster than the foreach kernel on these CPUs, deterministic
        self.opt = torch.optim.AdamW(
            self.policy.parameters(), lr=cfg.lr, betas=tuple(cfg.betas), weight_decay=cfg.weight_decay,
            fused=torch.device(device).type in ("cpu", "cuda"),
        )
        self.sched = cosine_with_warmup(self.opt, cfg.warmup_steps, self.total)
        self.ema = EMA(self.policy, cfg.ema_power, cfg.ema_inv_gamma, cfg.ema_min, cfg.ema_max)
        self.step = 0
        self.losses: list[float] = []
        self._perm_epoch = -1
        self._perm: torch.Tensor | None = None

    # ------------------------------------------------------------------ checkpoints
    def ckpt_dir(self, step: int) -> Path:
        return self.out / "checkpoints" / f"step_{step:07d}"

    def save(self) -> Path:
        final = self.ckpt_dir(self.step)
        latest = self.out / "latest.json"
        if final.is_dir() and latest.is_file() and read_json(latest).get("step") == self.step:
            return final  # this exact state is already on disk
        for stale in final.parent.glob("step_*.tmp*"):  # left by a crash in the middle of a save
            shutil.rmtree(stale, ignore_errors=True)
        tmp = final.with_name(final.name + ".tmp")
        tmp.mkdir(parents=True)
        meta = policy_metadata(self.cfg, self.step)
        atomic_save_safetensors(tmp / "model.safetensors", self.policy.state_dict(), meta)
        atomic_save_safetensors(tmp / "ema.safetensors", self.ema.shadow, meta)
        atomic_torch_save(tmp / "optimizer.pt", {"optimizer": self.opt.state_dict(), "lr_scheduler": self.sched.state_dict()})
        atomic_save_safetensors(tmp / "train_state.safetensors", {"loss": torch.tensor(self.losses, dtype=torch.float32)})
        atomic_write_json(
            tmp / "state.json",
            {
                "format": FORMAT,
                "step": self.step,
                "epoch": self.step // self.bpe,
                "batches_per_epoch": self.bpe,
                "total_steps": self.total,
                "ema_step": self.ema.step,
                "ema_decay": self.ema.decay(),
                "config": self.cfg.to_dict(),
                "data": str(self.data),
                "splits": self.splits,
                "versions": _versions(),
                "time": time.time(),
            },
        )
        if final.exists():
            shutil.rmtree(final)
        tmp.replace(final)
        rel = final.relative_to(self.out).as_posix()
        atomic_write_json(latest, {"checkpoint": rel, "step": self.step})
        atomic_save_safetensors(self.out / "policy.safetensors", self.ema.shadow, meta)
        atomic_write_json(
            self.out / "policy.json",
            {"format": FORMAT, "step": self.step, "checkpoint": rel, "config": self.cfg.to_dict(), "weights": "ema"},
        )
        plot_losses(self.out / "loss.png", self.losses, f"{self.cfg.variant} — step {self.step}/{self.total}",
                    self.cfg.prediction_type)
        self._prune(keep=final)
        return final

    def _prune(self, keep: Path) -> None:
        # only the folders this trainer names (step_ and 7 digits), never a symlink or a user's step_mine/
        dirs = sorted(p for p in (self.out / "checkpoints").glob("step_*")
                      if p.is_dir() and not p.is_symlink() and len(p.name) == 12 and p.name[5:].isdigit())
        old = [p for p in dirs if p != keep][: max(0, len(dirs) - max(1, self.cfg.keep_checkpoints))]
        for p in old:
            shutil.rmtree(p, ignore_errors=True)

    def try_resume(self) -> int | None:
        latest = self.out / "latest.json"
        if not latest.is_file():
            return None
        ck = self.out / read_json(latest)["checkpoint"]
        state = read_json(ck / "state.json")
        saved = config_from(state["config"], ck / "state.json")
        diff = {
            k: (v, getattr(self.cfg, k))
            for k, v in saved.to_dict().items()
            if k not in RESUMABLE_CHANGES and v != self.cfg.to_dict()[k]
        }
        if state.get("splits") != self.splits:
            diff["splits"] = (state.get("splits"), self.splits)
        if diff:
            raise CheckpointError(
                f"{ck / 'state.json'} was trained with a different config; refusing to resume into it "
                f"(field: saved vs now) {diff}; use another --out or delete the directory"
            )
        load_state_checked(self.policy, read_safetensors(ck / "model.safetensors", self.device), ck / "model.safetensors")
        ema_state = read_safetensors(ck / "ema.safetensors", self.device)
        check_state(self.policy, ema_state, ck / "ema.safetensors")
        self.ema.shadow = {k: v.clone() for k, v in ema_state.items()}
        self.ema.step = int(state["ema_step"])
        opt = read_torch(ck / "optimizer.pt", self.device)
        self.opt.load_state_dict(opt["optimizer"])
        self.sched.load_state_dict(opt["lr_scheduler"])
        if self.total != state["total_steps"]:  # max_steps changed: re-stretch the schedule
            self.sched = cosine_with_warmup(self.opt, self.cfg.warmup_steps, self.total)
            with warnings.catch_warnings():  # stepping the schedule alone is the point here
                warnings.simplefilter("ignore", UserWarning)
                for _ in range(int(state["step"])):
                    self.sched.step()
        self.losses = read_safetensors(ck / "train_state.safetensors")["loss"].tolist()
        self.step = int(state["step"])
        return self.step

    # ------------------------------------------------------------------ loop
    def batch_indices(self, step: int) -> torch.Tensor:
        epoch, b = divmod(step, self.bpe)
        if epoch != self._perm_epoch:
            self._perm = _epoch_perm(self.cfg.seed, epoch, len(self.ds))
            self._perm_epoch = epoch
        return self._perm[b * self.bs : (b + 1) * self.bs]

    def train_step(self) -> float:
        cfg = self.cfg
        self.policy.train()
        batch = self.ds.batch(self.batch_indices(self.step))
        seed = train_step_seed(cfg.seed, self.step)
        devices = [torch.device(self.device)] if torch.device(self.device).type == "cuda" else []
        with torch.random.fork_rng(devices=devices, device_type="cuda"):
            torch.manual_seed(seed)  # dropout
            gen = torch.Generator().manual_seed(seed)  # noise and timesteps
            loss = self.policy.compute_loss(batch, gen)
            self.opt.zero_grad(set_to_none=True)
            loss.backward()
        if cfg.grad_clip is not None:
            torch.nn.utils.clip_grad_norm_(self.policy.parameters(), cfg.grad_clip)
        self.opt.step()
        self.sched.step()
        self.ema.update(self.policy)
        self.step += 1
        value = float(loss.detach())
        if not math.isfinite(value):
            raise FloatingPointError(f"training loss became {value} at step {self.step}")
        self.losses.append(value)
        return value


def split_episodes_of(data: Path, splits) -> list[int]:
    """The store's committed episodes collected from the object splits ``splits`` (their info's ``split``),
    in store order; a DatasetError naming the splits it holds when none matches."""
    from afford_studio.data.dataset import select_episodes
    from afford_studio.data.replay import episode_infos
    from afford_studio.errors import DatasetError

    want = set(splits)
    chosen = select_episodes(data, lambda i: i.get("split") in want)
    if not chosen:
        held = sorted({str(i.get("split")) for i in episode_infos(data)})
        raise DatasetError(data, f"holds no episode of the splits {sorted(want)} (its episodes' splits: {held})")
    return chosen


def _store_points(data: Path, n_points: int) -> int:
    """Points per cloud in a replay store (its ``data/point_cloud`` shape), at least ``n_points``."""
    from afford_studio.data.replay import open_replay

    try:
        n = int(open_replay(data)["data/point_cloud"].shape[1])
    except Exception:  # the dataset's own checks report a broken store with its typed error
        return n_points
    return max(n, n_points)


def _default_device() -> str:
    return "cuda" if torch.cuda.is_available() else "cpu"


def train_policy(
    cfg: PolicyConfig,
    data: str | Path,
    out: str | Path,
    device: str | None = None,
    stop_at: int | None = None,
    progress: bool = True,
    resume: bool = True,
    splits: tuple[str, ...] | None = None,
) -> TrainResult:
    """Train ``cfg`` on the zarr replay buffer ``data`` into run directory ``out`` (resuming if possible).

    ``stop_at``: stop (with a checkpoint) once this many steps are done, as an interruption would; the
    next call continues. ``resume=False`` refuses to run into a directory that has checkpoints. ``splits``:
    train on the episodes collected from those object splits only (``split_episodes_of``); a resumed run
    must name the same ones.
    Returns a :class:`TrainResult`; the deployable EMA policy is ``out/policy.safetensors``.
    """
    from tqdm import tqdm

    cfg.validate()
    t0 = time.time()
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise CheckpointError(f"{out}: the run folder exists and is not a folder")
    device = device or _default_device()
    tr = _Trainer(cfg, Path(data), out, device, progress, splits)  # the dataset is checked before the run folder is made
    out.mkdir(parents=True, exist_ok=True)
    if not resume and (out / "latest.json").exists():
        raise CheckpointError(f"{out} already holds a run (latest.json); pass resume=True or another directory")
    resumed = tr.try_resume()
    cfg = tr.cfg  # the trainer may have taken the store's state / action widths (another robot's data)
    atomic_write_json(out / "run.json", {"format": FORMAT, "config": cfg.to_dict(), "data": str(data),
                                         "splits": tr.splits})
    end = tr.total if stop_at is None else min(tr.total, stop_at)

    interrupted = False
    old_handler = None
    if threading.current_thread() is threading.main_thread():
        def _sigterm(signum, frame):  # turn SIGTERM into a graceful stop
            raise KeyboardInterrupt

        old_handler = signal.signal(signal.SIGTERM, _sigterm)
    bar = tqdm(total=tr.total, initial=tr.step, disable=not progress, desc=f"train {cfg.variant}", dynamic_ncols=True)
    try:
        while tr.step < end:
            loss = tr.train_step()
            bar.update(1)
            if tr.step % 10 == 0 or tr.step == end:
                bar.set_postfix(loss=f"{loss:.4f}", lr=f"{tr.sched.get_last_lr()[0]:.2e}")
            if tr.step % cfg.checkpoint_every == 0 and tr.step < end:
                tr.save()
    except KeyboardInterrupt:
        interrupted = True
    finally:
        bar.close()
        if old_handler is not None:
            signal.signal(signal.SIGTERM, old_handler)
        if tr.step > 0 or not (out / "latest.json").exists():
            tr.save()
    if interrupted:
        raise KeyboardInterrupt(f"training interrupted at step {tr.step}; checkpoint saved in {out}, rerun to resume")
    return TrainResult(
        out=out,
        step=tr.step,
        total_steps=tr.total,
        losses=list(tr.losses),
        resumed_from=resumed,
        seconds=time.time() - t0,
        policy_path=out / "policy.safetensors",
    )
