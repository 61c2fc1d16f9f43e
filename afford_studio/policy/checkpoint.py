"""Checkpoint files of a training run and ``load_policy``.

Run directory layout (written by ``afford_studio.policy.train``; every file is written to a temporary
name first and moved into place with ``os.replace``):

    run.json                      config + data path of the run (checked on resume)
    latest.json                   {"checkpoint": "checkpoints/step_0000500", "step": 500}
    checkpoints/step_XXXXXXX/     one complete training state:
        model.safetensors         raw weights (normalizer statistics included)
        ema.safetensors           EMA weights (what is deployed)
        optimizer.pt              {"optimizer": ..., "lr_scheduler": ...}: tensors and plain Python
                                  values only, loads with ``torch.load(weights_only=True)``
        train_state.safetensors   per-step training loss (S,)
        state.json                step, epoch, config, EMA step, library versions
    policy.safetensors            EMA weights of the latest checkpoint, config JSON in the metadata
    policy.json                   the same config, step, source checkpoint (human readable)
    loss.png                      training curve

No pickles: only safetensors, JSON, and the weights-only torch format for the optimizer.

Loading checks, in order, before a network is built: the JSON files parse within the size/depth limits and
hold the keys they must; ``policy.json`` (when present) agrees with the config stored in the weights file;
the file's tensor shapes (read from the safetensors header, nothing loaded) match a network built from the
config on PyTorch's ``meta`` device (no memory allocated, so a config asking for huge widths fails in
milliseconds); then the weights load and must be finite. Every failure is a ``CheckpointError`` naming the
file.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, safe_open, save_file

from afford_studio.errors import AffordStudioError, check_regular_file, load_json_file
from afford_studio.io import atomic_write_bytes, atomic_write_with  # noqa: F401 (atomic_write_bytes re-exported)
from afford_studio.io import atomic_write_json as _io_write_json
from afford_studio.policy.config import PolicyConfig
from afford_studio.policy.variants import same_network
from afford_studio.policy.policy import AffordancePolicy

FORMAT = "afford_studio.policy/1"


class CheckpointError(AffordStudioError, RuntimeError):
    """A checkpoint is missing, corrupt, or does not fit the requested policy (message names the file)."""


# ---------------------------------------------------------------------- atomic writes
# One home: afford_studio.io (atomic_write_bytes is re-exported from here for older callers).


def atomic_write_json(path: Path, obj: Any) -> None:
    _io_write_json(path, obj, indent=2, sort_keys=True)


def atomic_save_safetensors(path: Path, tensors: dict[str, torch.Tensor], metadata: dict[str, str] | None = None) -> None:
    data = {k: v.detach().contiguous().cpu() for k, v in tensors.items()}
    atomic_write_with(path, lambda tmp: save_file(data, str(tmp), metadata=metadata))


def atomic_torch_save(path: Path, obj: Any) -> None:
    atomic_write_with(path, lambda tmp: torch.save(obj, str(tmp)))


# ---------------------------------------------------------------------- reading
#: a safetensors header (JSON) larger than this is refused before it is parsed
MAX_SAFETENSORS_HEADER = 16 * 1024 * 1024
_DTYPE_BYTES = {"BOOL": 1, "U8": 1, "I8": 1, "F8_E4M3": 1, "F8_E5M2": 1, "I16": 2, "U16": 2, "F16": 2, "BF16": 2,
                "I32": 4, "U32": 4, "F32": 4, "I64": 8, "U64": 8, "F64": 8}


def _regular_file(path: Path) -> None:
    """``CheckpointError`` unless ``path`` is a regular file (after symlinks): missing, a folder, a FIFO (its
    reader would block) or a device (``/dev/zero`` never ends) are refused before anything is read."""
    import os

    if not os.path.lexists(path):
        raise CheckpointError(f"missing file {path}")
    check_regular_file(path, CheckpointError)


def check_safetensors_file(path: Path) -> None:
    """Check a safetensors file's layout from its header alone: a bounded JSON header, known dtypes, and
    tensors whose byte ranges match their shapes and tile the data exactly up to the end of the file. A
    header-only file, one claiming 2^46 elements or one cut short is refused before any tensor is read."""
    import math
    import os
    import struct

    path = Path(path)
    _regular_file(path)
    size = os.stat(path).st_size
    try:
        with open(path, "rb") as f:
            head = f.read(8)
            if len(head) < 8:
                raise CheckpointError(f"corrupt safetensors file {path}: {size} bytes, shorter than its header")
            (n,) = struct.unpack("<Q", head)
            if n > MAX_SAFETENSORS_HEADER or 8 + n > size:
                raise CheckpointError(f"corrupt safetensors file {path}: header of {n} bytes in a file of {size}")
            header = json.loads(f.read(n).decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise CheckpointError(f"corrupt safetensors file {path}: unreadable header ({exc})") from None
    if not isinstance(header, dict):
        raise CheckpointError(f"corrupt safetensors file {path}: the header is not a JSON object")
    spans = []
    for name, t in header.items():
        if name == "__metadata__":
            continue
        ok = isinstance(t, dict) and t.get("dtype") in _DTYPE_BYTES and isinstance(t.get("shape"), list) and \
            isinstance(t.get("data_offsets"), list) and len(t["data_offsets"]) == 2
        ok = ok and all(isinstance(d, int) and not isinstance(d, bool) and d >= 0 for d in t["shape"] + t["data_offsets"])
        if not ok:
            raise CheckpointError(f"corrupt safetensors file {path}: tensor {str(name)[:80]!r} has a malformed entry")
        begin, end = t["data_offsets"]
        want = math.prod(t["shape"]) * _DTYPE_BYTES[t["dtype"]]
        if end - begin != want:
            raise CheckpointError(f"corrupt safetensors file {path}: tensor {str(name)[:80]!r} of shape {t['shape']} "
                                  f"needs {want} bytes, its data range holds {end - begin}")
        spans.append((begin, end))
    spans.sort()
    at = 0
    for begin, end in spans:
        if begin != at:
            raise CheckpointError(f"corrupt safetensors file {path}: tensor data ranges overlap or leave gaps")
        at = end
    if 8 + n + at != size:
        raise CheckpointError(f"corrupt safetensors file {path}: the header describes {at} bytes of tensor data, "
                              f"the file holds {size - 8 - n}")


def read_json(path: Path, keys: tuple[str, ...] = ()) -> dict:
    """A JSON object file holding ``keys`` (``CheckpointError`` naming the file otherwise)."""
    path = Path(path)
    _regular_file(path)
    try:
        d = load_json_file(path, AffordStudioError)
    except AffordStudioError as e:
        raise CheckpointError(f"corrupt JSON file {path}: {e.problem}") from None
    if not isinstance(d, dict):
        raise CheckpointError(f"corrupt JSON file {path}: must hold a JSON object")
    missing = [k for k in keys if k not in d]
    if missing:
        raise CheckpointError(f"{path}: missing key {missing[0]!r}")
    return d


def read_safetensors(path: Path, device: str | torch.device = "cpu", finite: bool = True) -> dict[str, torch.Tensor]:
    """All tensors of a safetensors file; with ``finite`` every floating tensor must be free of NaN/inf."""
    path = Path(path)
    check_safetensors_file(path)
    try:
        state = load_file(str(path), device=str(device))
    except (SafetensorError, OSError, ValueError, RuntimeError) as e:
        raise CheckpointError(f"corrupt safetensors file {path}: {e}") from e
    if finite:
        bad = [k for k, v in state.items() if v.is_floating_point() and not bool(torch.isfinite(v).all())]
        if bad:
            raise CheckpointError(f"{path}: {len(bad)} tensors hold NaN or inf ({', '.join(bad[:4])})")
    return state


def file_shapes(path: Path) -> dict[str, tuple[int, ...]]:
    """Tensor name -> shape from a safetensors header (no tensor data is read)."""
    path = Path(path)
    check_safetensors_file(path)
    try:
        with safe_open(str(path), framework="pt") as f:
            return {k: tuple(f.get_slice(k).get_shape()) for k in f.keys()}
    except (SafetensorError, OSError, ValueError, RuntimeError) as e:
        raise CheckpointError(f"corrupt safetensors file {path}: {e}") from e


def expected_shapes(cfg: PolicyConfig) -> dict[str, tuple[int, ...]]:
    """State-dict shapes of the policy ``cfg`` describes, from a network built on the ``meta`` device."""
    with torch.device("meta"):
        nets = torch.nn.ModuleDict(AffordancePolicy.networks(cfg))
    return {k: tuple(v.shape) for k, v in nets.state_dict().items()}


def check_file_shapes(cfg: PolicyConfig, weights: Path) -> None:
    """Compare the file's tensor shapes with the config's network before anything is allocated."""
    _compare_shapes(expected_shapes(cfg), file_shapes(weights), weights)


def safetensors_metadata(path: Path) -> dict[str, str]:
    path = Path(path)
    check_safetensors_file(path)
    try:
        with safe_open(str(path), framework="pt") as f:
            return dict(f.metadata() or {})
    except (SafetensorError, OSError, ValueError) as e:
        raise CheckpointError(f"corrupt safetensors file {path}: {e}") from e


def read_torch(path: Path, device: str | torch.device = "cpu") -> Any:
    path = Path(path)
    _regular_file(path)
    try:
        return torch.load(str(path), map_location=device, weights_only=True)
    except Exception as e:  # unpickling errors come in many types
        raise CheckpointError(f"corrupt or unsafe torch file {path}: {e}") from e


def config_from(d: dict, source: Path) -> PolicyConfig:
    if not isinstance(d, dict):
        raise CheckpointError(f"{source}: the stored policy config must be a JSON object, got {type(d).__name__}")
    try:
        return PolicyConfig.from_dict(d)
    except (TypeError, ValueError, OverflowError) as e:
        raise CheckpointError(f"{source}: the stored policy config is invalid: {e}") from e


def check_state(model: torch.nn.Module, state: dict[str, torch.Tensor], source: Path) -> None:
    """Raise ``CheckpointError`` listing missing/unexpected/mis-shaped keys of ``state`` for ``model``."""
    _compare_shapes({k: tuple(v.shape) for k, v in model.state_dict().items()},
                    {k: tuple(v.shape) for k, v in state.items()}, source)


def _compare_shapes(expected: dict[str, tuple[int, ...]], state: dict[str, tuple[int, ...]], source: Path) -> None:
    missing = [k for k in expected if k not in state]
    unexpected = [k for k in state if k not in expected]
    shapes = [
        f"{k}: file {state[k]} vs policy {v}"
        for k, v in expected.items()
        if k in state and state[k] != v
    ]
    if missing or unexpected or shapes:
        parts = []
        if shapes:
            parts.append(f"{len(shapes)} shape mismatches ({'; '.join(shapes[:4])})")
        if missing:
            parts.append(f"{len(missing)} missing keys ({', '.join(missing[:4])})")
        if unexpected:
            parts.append(f"{len(unexpected)} unexpected keys ({', '.join(unexpected[:4])})")
        raise CheckpointError(f"{source} does not fit the policy built from its config: " + "; ".join(parts))


def load_state_checked(model: torch.nn.Module, state: dict[str, torch.Tensor], source: Path) -> None:
    """``model.load_state_dict(state)`` after :func:`check_state`."""
    check_state(model, state, source)
    model.load_state_dict(state, strict=True)


# ---------------------------------------------------------------------- loading a policy
def _confined(path: Path, run: Path, what: str) -> Path:
    """``path`` after resolving every symlink, refused unless it stays inside the run folder ``run``."""
    real, root = path.resolve(), run.resolve()
    if real != root and root not in real.parents:
        raise CheckpointError(f"{path}: {what} resolves to {real}, outside the run folder {root}")
    return real


def resolve_weights(path: Path, ema: bool = True, _run: Path | None = None) -> tuple[Path, PolicyConfig]:
    """Find the weights file and config for ``path`` (a run dir, a checkpoint dir or a .safetensors file).

    The folder ``latest.json`` names must be inside the run after resolving symlinks (a step folder that
    links elsewhere is refused), and so must every file read from it."""
    path = Path(path)
    if _run is not None:
        _confined(path, _run, "the checkpoint named by latest.json")
        for name in ("state.json", "ema.safetensors", "model.safetensors"):
            if (path / name).exists() or (path / name).is_symlink():
                _confined(path / name, _run, name)
    if not path.exists():
        raise CheckpointError(f"no checkpoint at {path} (the path does not exist)")
    if path.is_file():
        meta = safetensors_metadata(path)
        if "config" in meta:
            try:
                stored = json.loads(meta["config"])
            except (json.JSONDecodeError, RecursionError) as e:
                raise CheckpointError(f"{path}: the 'config' metadata is not valid JSON ({e})") from None
            if not isinstance(stored, dict):
                raise CheckpointError(f"{path}: the 'config' metadata must be a JSON object")
            return path, config_from(stored, path)
        side = path.parent / "state.json"
        if side.is_file():
            return path, config_from(read_json(side, ("config",))["config"], side)
        raise CheckpointError(f"{path} carries no policy config (no 'config' metadata, no state.json beside it)")
    if (path / "state.json").is_file():  # a checkpoint directory
        state = read_json(path / "state.json", ("config",))
        return path / ("ema.safetensors" if ema else "model.safetensors"), config_from(state["config"], path / "state.json")
    if ema and (path / "policy.safetensors").is_file():  # a run directory
        weights, cfg = resolve_weights(path / "policy.safetensors")
        if (path / "policy.json").is_file():
            side = read_json(path / "policy.json", ("config",))
            side_cfg = config_from(side["config"], path / "policy.json")
            if side_cfg.to_dict() != cfg.to_dict():
                diff = sorted(k for k, v in side_cfg.to_dict().items() if cfg.to_dict().get(k) != v)
                raise CheckpointError(f"{path / 'policy.json'} disagrees with the config stored in {weights} "
                                      f"(fields {', '.join(diff[:6])})")
        return weights, cfg
    if (path / "latest.json").exists() or (path / "latest.json").is_symlink():
        latest = read_json(path / "latest.json", ("checkpoint",))  # a regular file of bounded size
        rel = latest["checkpoint"]
        if not isinstance(rel, str) or Path(rel).is_absolute() or ".." in Path(rel).parts:
            raise CheckpointError(f"{path / 'latest.json'}: checkpoint must be a relative path inside the run, got {rel!r}")
        return resolve_weights(path / rel, ema=ema, _run=path)
    raise CheckpointError(
        f"{path} holds no policy: expected policy.safetensors, latest.json (a run directory) or state.json "
        "(a checkpoint directory)"
    )


def load_policy(
    path: str | Path,
    variant: str | None = None,
    ema: bool = True,
    device: str | torch.device | None = None,
    expect: dict[str, Any] | None = None,
) -> AffordancePolicy:
    """Load a trained policy (EMA weights by default) in eval mode.

    ``path``: a run directory (its ``policy.safetensors``, else its latest checkpoint), a checkpoint
    directory, or a ``.safetensors`` file with the config in its metadata. ``variant``: raise
    ``CheckpointError`` unless the checkpoint is that variant. ``expect``: other config fields that must
    match (e.g. ``{"n_obs": 2, "horizon": 16}``). ``device``: default CUDA when available.
    """
    weights, cfg = resolve_weights(Path(path), ema=ema)
    if variant is not None and cfg.variant != variant:
        raise CheckpointError(
            f"{weights} is a {cfg.variant!r} policy, expected {variant!r}"
            + (" (afforddp and contact_traj share one network; pass variant=None to load it anyway)"
               if same_network(cfg.variant, variant) else "")
        )
    for k, v in (expect or {}).items():
        have = getattr(cfg, k, None)
        if isinstance(have, tuple):
            v = tuple(v)
        if have != v:
            raise CheckpointError(f"{weights}: config field {k} is {have!r}, expected {v!r}")
    if device is None:
        device = "cuda" if torch.cuda.is_available() else "cpu"
    check_file_shapes(cfg, weights)  # before anything is allocated
    state = read_safetensors(weights)
    policy = AffordancePolicy(cfg)
    load_state_checked(policy, state, weights)
    return policy.to(device).eval()


def check_checkpoint(path: str | Path, variant: str | None = None) -> PolicyConfig:
    """Every check :func:`load_policy` makes (files, config, shapes, finite weights), on the CPU, so a
    command refuses a bad checkpoint before its first episode; returns the checkpoint's config."""
    return load_policy(path, variant=variant, device="cpu").cfg


def policy_metadata(cfg: PolicyConfig, step: int) -> dict[str, str]:
    return {"format": FORMAT, "config": json.dumps(cfg.to_dict()), "step": str(step)}
