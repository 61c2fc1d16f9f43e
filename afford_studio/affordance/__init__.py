"""Affordance memory, retrieval and transfer (AffordDP sections 3.1-3.2; docs/method.md, sections 1-4).

Modules
    memory     ``AffordanceMemory`` / ``MemoryEntry``: the on-disk memory (atomic writes, lazy loading, corrupt
               entries skipped with a ``MemoryEntryWarning``).
    retrieval  ``retrieve``: cosine similarity of crop embeddings among entries of the same task.
    static     ``StaticTransfer``: dense-feature contact matching + ``HandleRefiner`` (handle-aware snapping).
    geometry   planes, handle detection, edge walks on the front plane.
    parts      ``GeometricPartSegmenter``: promptable part (handle + panel) segmentation; ``panel_extents``.
    dynamic    ``register_parts`` (point-to-plane ICP, multi-start), ``transfer_trajectory``,
               ``articulated_transfer`` (frame alignment + hinge side + arc rebuild).
    pipeline   ``TransferPipeline`` / ``TransferResult``: the one call the policy, evaluator and
               studio use; ``override()`` for user corrections.
    bench      ``run_transfer_bench``: the transfer benchmark behind ``afford-studio transfer-bench``.
    commands   CLI: ``memory`` (build/list/add/remove/repair), ``transfer``, ``transfer-bench``.

Where this differs from the paper (all switchable, all measured by ``transfer-bench`` variants)
    * Features: no SD/DINOv2/CLIP weights exist offline here; the defaults are EfficientNet-Lite0 (global) and
      XFeat + EfficientNet-Lite0 stride-8/16 maps (dense), fused like SD-DINOv2 (per-map L2 norm, one grid,
      concatenation). CLIP and DINOv2 load from local weights when configured ("clip:<path>", "dinov2:<path>",
      or ``$AFFORD_STUDIO_ENCODER`` / ``$AFFORD_STUDIO_DENSE``).
    * Static refinement (on by default): the feature argmax alone often lands beside the handle or on a twin
      handle; the contact moves onto a detected handle's outward face (the catalog's contact definition),
      the handle chosen by feature score (mean score map of the top-3 retrieved sources) + panel-size
      similarity to the source parts (a drawer front is not an oven door) + a spatial prior from the
      demonstrations' contact positions (the task places the target handle in front of the robot).
    * Rotation: default ``rotation="frame"``: R aligns the source and target handle frames (handle axis, panel
      normal, in-plane perpendicular), with the sign chosen so the door's hinge sits on the panel's far edge
      from the handle (found by walking the panel to its edges; twin handles bound the walk). Part-level ICP
      (the paper) still runs and its fitness is reported; ``rotation="icp"`` uses its R (identity + 4 PCA
      starts, best fitness, ties to the smallest rotation).
    * Scale (docs/method.md, section 4): the release's unit-sphere ICP rescales tau by the part-size ratio
      (``scale_mode="part"``); the paper's formula does not scale (``"none"``). Default ``"arc"``: door arcs are
      rebuilt about the *target* hinge (radius = distance from the handle to the panel's far edge, the source's
      opening angles and out-of-plane hinge offset), because the hinge-to-handle radius is what differs between
      doors; drawer paths stay rigid (same pull length, direction along the rotated panel normal).
"""
