"""Build-and-cache of catalog instances: ``get_asset(category, seed)``.

Generated files are cached under ``$AFFORD_STUDIO_CACHE`` (default ``~/.cache/afford-studio``)
``/assets/<category>/<seed>-v<CATALOG_VERSION>/`` and written atomically (temp folder + rename), so
concurrent workers and interrupted builds never see half-written instances; when two processes build the
same instance at once, the first rename wins and the other uses its folder.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from functools import lru_cache
from pathlib import Path

import numpy as np

from afford_studio.assets.annotation import AssetInstance, annotate, choose_default_part
from afford_studio.assets.generators import CATEGORIES
from afford_studio.assets.urdf import postprocess
from afford_studio.io import to_jsonable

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


@lru_cache(maxsize=256)
def get_asset(category: str, seed: int) -> AssetInstance:
    """Build (or load from the cache) the instance ``(category, seed)``; any integer seed works."""
    if category not in CATEGORIES:
        from afford_studio.errors import UnknownName

        raise UnknownName("--category", f"unknown category {str(category)[:80]!r}; choose one of {sorted(CATEGORIES)}")
    seed = int(seed)
    final = _instance_dir(category, seed)
    meta = final / "instance.json"
    if meta.is_file():
        d = json.loads(meta.read_text())
        d["urdf"] = str(final / "object.urdf")
        return AssetInstance.from_json(d)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{seed}.", dir=final.parent))
    try:
        inst = _build(category, seed, tmp)
        d = inst.to_json()
        d["urdf"] = "object.urdf"
        (tmp / "instance.json").write_text(json.dumps(d, indent=1))
        os.chmod(tmp, 0o755)
        try:
            os.rename(tmp, final)
        except OSError:  # another process won the race: use theirs
            shutil.rmtree(tmp, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    d = json.loads(meta.read_text())
    d["urdf"] = str(final / "object.urdf")
    return AssetInstance.from_json(d)
