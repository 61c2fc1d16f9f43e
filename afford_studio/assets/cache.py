"""Build-and-cache of catalog instances: ``get_asset(category, seed)``.

Generated files are cached under ``$AFFORD_STUDIO_CACHE`` (default ``~/.cache/afford-studio``)
``/assets/<category>/<seed>-v<CATALOG_VERSION>/`` and written atomically (temp folder + rename), so
concurrent workers and interrupted builds never see half-written instances; when two processes build the
same instance at once, the first rename wins and the other uses its folder.
"""

from __future__ import annotations

import json
import logging
import os
import secrets
import shutil
import tempfile
from functools import lru_cache
from pathlib import Path

import numpy as np

from afford_studio.assets.annotation import AssetInstance, annotate, choose_default_part
from afford_studio.assets.generators import CATEGORIES
from afford_studio.assets.urdf import postprocess
from afford_studio.errors import AffordStudioError, check_regular_file, load_json_file
from afford_studio.io import to_jsonable

log = logging.getLogger(__name__)

CATALOG_VERSION = 8  # cache folder version: bump on any change of files or annotations
GEOMETRY_STREAM = 6  # random stream of the shape parameters: bump only to re-draw every instance


def cache_root() -> Path:
    return Path(os.environ.get("AFFORD_STUDIO_CACHE", Path.home() / ".cache" / "afford-studio"))


def _instance_dir(category: str, seed: int) -> Path:
    return cache_root() / "assets" / category / f"{seed}-v{CATALOG_VERSION}"


def _build(category: str, seed: int, out: Path) -> AssetInstance:
    import scene_synthesizer as synth

    cat = CATEGORIES[category]
    rng = np.random.default_rng([GEOMETRY_STREAM, _stable_hash(category), seed])
    mesh_tmp = tempfile.mkdtemp(prefix="ss-mesh-")
    try:
        asset, params = cat.make(rng, mesh_tmp)
        scene = synth.Scene()
        scene.add_object(asset, "obj")
        urdf = out / "object.urdf"
        scene.export(str(urdf))
    finally:
        shutil.rmtree(mesh_tmp, ignore_errors=True)
    link_T, root = postprocess(urdf, cat, rng)
    parts, bounds = annotate(urdf, root, link_T, params.get("handle_type", "box_bar"))
    stand = float(rng.uniform(*cat.stand)) if cat.stand[1] > 0 else 0.0
    default = choose_default_part(parts, cat.kinds, stand)
    if default is None:
        raise RuntimeError(f"{category} seed {seed}: no graspable {cat.kinds} part")
    params = {k: v for k, v in params.items() if k not in ("tmp_mesh_dir",)}
    if isinstance(params.get("handle_shape_args"), dict):
        params["handle_shape_args"] = {k: v for k, v in params["handle_shape_args"].items() if k != "tmp_mesh_dir"}
    inst = AssetInstance(category=category, seed=int(seed), urdf=str(urdf), parts=parts, default_part=default,
                         bounds=bounds, params=to_jsonable(params), stand_height=float(stand))
    return inst


def _stable_hash(s: str) -> int:
    import zlib

    return zlib.crc32(s.encode())


class AssetCacheError(AffordStudioError, OSError):
    """The asset cache cannot hold a new instance (its folder is a file, unwritable, full)."""


def _load_instance(final: Path) -> AssetInstance | None:
    """The instance cached in ``final``, or None when there is none or it is damaged (logged): its
    ``instance.json`` and ``object.urdf`` must be regular files resolving inside the cache root (a FIFO
    would block, ``/dev/zero`` never ends, a link could read any file), the JSON bounded and a complete
    instance record."""
    if not final.exists() and not final.is_symlink():
        return None
    root = cache_root()
    meta, urdf = final / "instance.json", final / "object.urdf"
    try:
        for f in (meta, urdf):
            if not f.exists() and not f.is_symlink():
                raise AffordStudioError(f, "file is missing")
            check_regular_file(f, AffordStudioError, root=root)
        d = load_json_file(meta, AffordStudioError)
        if not isinstance(d, dict):
            raise AffordStudioError(meta, "not an instance record (a JSON object)")
        d["urdf"] = str(urdf)
        inst = AssetInstance.from_json(d)
        if inst.default_part not in inst.parts:
            raise AffordStudioError(meta, f"default part {inst.default_part!r} is not one of its parts")
        return inst
    except AffordStudioError as exc:
        log.warning("asset cache %s is damaged (%s); building it again", final, exc)
    except Exception as exc:  # a record with missing or mistyped fields
        log.warning("asset cache %s is damaged (%s: %s); building it again", final, exc.__class__.__name__, exc)
    return None


@lru_cache(maxsize=256)
def get_asset(category: str, seed: int) -> AssetInstance:
    """Build (or load from the cache) the instance ``(category, seed)``; any integer seed works.

    A damaged cached instance is built again; the damaged folder is renamed aside (``.damaged-<name>-<random>``,
    never deleted: it may hold what a link pointed to) and the new one takes its place."""
    if category not in CATEGORIES:
        from afford_studio.errors import UnknownName

        raise UnknownName("--category", f"unknown category {str(category)[:80]!r}; choose one of {sorted(CATEGORIES)}")
    seed = int(seed)
    if seed < 0:  # numpy's generators take no negative seed
        from afford_studio.errors import UsageError

        raise UsageError("--seed", f"instance seed {seed}: must be a non-negative integer")
    final = _instance_dir(category, seed)
    inst = _load_instance(final)
    if inst is not None:
        return inst
    try:
        final.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{seed}.", dir=final.parent))
    except OSError as exc:
        raise AssetCacheError(final.parent, f"cannot write the asset cache ({exc.strerror or exc}); set "
                                            "AFFORD_STUDIO_CACHE to a writable folder") from None
    try:
        inst = _build(category, seed, tmp)
        d = inst.to_json()
        d["urdf"] = "object.urdf"
        (tmp / "instance.json").write_text(json.dumps(d, indent=1))
        os.chmod(tmp, 0o755)
        if final.exists() or final.is_symlink():
            if _load_instance(final) is not None:  # another process built it meanwhile: use theirs
                shutil.rmtree(tmp, ignore_errors=True)
                return _load_instance(final)
            try:  # still damaged: set it aside, never delete it (it may hold what a link pointed to)
                os.rename(final, final.parent / f".damaged-{final.name}-{secrets.token_hex(4)}")
            except FileNotFoundError:
                pass  # another process set it aside first
        try:
            os.rename(tmp, final)
        except OSError:  # another process won the race: use theirs
            shutil.rmtree(tmp, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    inst = _load_instance(final)
    if inst is None:
        raise AssetCacheError(final, "the instance written there cannot be read back; remove this folder")
    return inst
