"""The object catalog: articulated objects generated from (category, seed) with scene-synthesizer 1.15.

Every instance is a URDF written by ``scene_synthesizer`` (procedural cabinets, drawers, microwave,
refrigerator, range/oven, dishwasher, wall cabinet, kitchen island), with sizes and handle shapes sampled
from ``numpy.random.default_rng(seed)`` and scaled to a *toy kitchen* the Panda can reach (a 0.8-1 m
refrigerator, a 0.6-0.75 m range, ...). The exported URDF is post-processed for physics:

* sane inertials (solid-box inertia of each link's geometry, mass clamped to 0.2-3 kg; scene-synthesizer
  writes mass 0.1 kg with inertia 1 kg m^2);
* curved mesh handles get their collision split into convex slices along the handle (SAPIEN would take
  the convex hull of the whole U-shaped handle and fill the gap the fingers need);
* per-category colours.

Annotations (``PartAnnotation``) come from the geometry itself, in the object frame at the closed
configuration: joint name/type/axis/origin/limits, the handle's grip bar as an oriented box, the
contact point (the middle of the bar's outward face, on the handle mesh), the grasp frame (TCP target)
and the opening motion. Object frame: scene-synthesizer's, front = -y, z up, base on z = 0.

Generated files are cached under ``$AFFORD_STUDIO_CACHE`` (default ``~/.cache/afford-studio``)
``/assets/<category>/<seed>-v<CATALOG_VERSION>/`` and written atomically (temp folder + rename), so
concurrent workers and interrupted builds never see half-written instances.

The catalog is split by concern; this module is its public face (every name below stays importable here):

==============================  ==========================================================================
``assets/generators.py``        ``Category``, ``CATEGORIES``, ``categories()``: the procedural generators
``assets/urdf.py``              URDF post-processing (inertials, convex handle slices, colours), URDF reading
``assets/annotation.py``        ``HandleBox``, ``PartAnnotation``, ``AssetInstance``, ``annotate``,
                                ``choose_default_part``
``assets/cache.py``             ``get_asset``, ``cache_root``, ``CATALOG_VERSION``: build once, cache on disk
==============================  ==========================================================================
"""

from __future__ import annotations

from afford_studio.assets.annotation import (
    DOOR_OPEN_TARGET, DRAWER_OPEN_TARGET, DROP_DOOR_OPEN_TARGET, FRONT_NORMAL, AssetInstance, HandleBox, PartAnnotation,
    choose_default_part,
)
from afford_studio.assets.cache import CATALOG_VERSION, GEOMETRY_STREAM, cache_root, get_asset
from afford_studio.assets.generators import CATEGORIES, Category, categories

__all__ = [
    "CATALOG_VERSION", "GEOMETRY_STREAM", "CATEGORIES", "Category", "categories", "cache_root", "get_asset",
    "AssetInstance", "HandleBox", "PartAnnotation", "choose_default_part", "FRONT_NORMAL",
    "DOOR_OPEN_TARGET", "DROP_DOOR_OPEN_TARGET", "DRAWER_OPEN_TARGET",
]
