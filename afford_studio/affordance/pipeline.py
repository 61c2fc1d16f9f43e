"""The affordance transfer pipeline: one call from an RGB-D scene + task to (c_T, tau_T).

    pipe = TransferPipeline(memory)                # loads the models once
    res = pipe.transfer(scene, "OpenDoor")         # TransferResult
    res2 = pipe.override(res, contact=p3d)         # user-corrected contact: re-runs parts + ICP + tau only
    res3 = pipe.override(res, pixel=(u, v), source="entry-id")
    res4 = pipe.override(res2, contact=p3d, correction="full")  # the first transfer's full ICP for a correction

A correction's ICP (``override``) takes the fast path by default (``CorrectionSettings``): a transfer and the
overrides made from it share a ``PartRegistry`` of the part registrations computed so far, so a click on a
part already registered with the same source reuses or warm-starts from that registration, and a click on a
new part runs the full set of starts on fewer points. ``transfer()`` always runs the full registration.

Stages (``TransferResult.timings`` keys): ``segment`` (object mask), ``embed`` (global feature), ``retrieve``,
``static`` (dense features + matching + refinement), ``parts`` (part segmentation, source and target),
``icp``, ``trajectory``, ``total``.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from afford_studio.affordance.dynamic import (HORIZONTAL_BAR_Z, RegistrationResult, arc_scale, articulated_transfer,
                                              register_parts, transfer_trajectory)
from afford_studio.affordance.geometry import Handle, detect_handles
from afford_studio.affordance.memory import AffordanceMemory, EntryUnreadable, MemoryEntry
from afford_studio.affordance.parts import (GeometricPartSegmenter, PartSegmentation, PartSegmenter,
                                           description_extents)
from afford_studio.affordance.retrieval import Retrieved, embed_scene, retrieve
from afford_studio.affordance.static import DenseView, StaticResult, StaticTransfer, nearest_mask_pixel
from afford_studio.affordance.structure import PartDesignation, parse_designation
from afford_studio.perception.features import (DenseFeaturizer, GlobalEncoder, make_featurizer, make_global_encoder,
                                               torch_threads)
from afford_studio.perception.rgbd import RGBDScene
from afford_studio.tasks import get_task
from afford_studio.perception.segmentation import AutoSegmenter, ObjectSegmenter


LOW_FITNESS = 0.75  # ICP inlier fraction under which a transfer is flagged (``TransferResult.warnings``)
FAR_PART_M = 0.05  # aligned source part centre this far from the target part's: flagged
HANDLE_AXIS_RADIUS = 0.03  # metres: a handle bar this near the contact is the one it holds (``handle_axis``)


@dataclass
class PartCandidate:
    """One candidate part of the target for the transferred contact (the part-level choice's ranking)."""

    part_id: int  # index of the candidate among the target's detected handles (stable within one result)
    score: float  # the choice's total score (higher = better; the chosen part has the highest)
    contact: np.ndarray  # (3,) world contact the transfer would use on this part
    pixel: np.ndarray  # (2,) (u, v) image pixel of ``contact``
    description: dict = field(default_factory=dict)  # the part's description (kind, pos, rank, size, hinge)
    terms: dict = field(default_factory=dict)  # score terms (feature, describe, world)

    def to_dict(self) -> dict[str, Any]:
        return {"part_id": self.part_id, "score": round(self.score, 4), "contact": self.contact.tolist(),
                "pixel": [float(x) for x in self.pixel], "description": self.description, "terms": self.terms}


@dataclass(frozen=True)
class CorrectionSettings:
    """How ``override()`` re-registers the parts after a user correction (``mode="fast"``, the default), or
    not (``mode="full"``: exactly the first transfer's registration, ``register_parts`` defaults).

    The fast path looks the clicked target part up in the transfer chain's ``PartRegistry`` (same source
    entry only): an identical part mask reuses that registration (no ICP); a part overlapping a registered one
    by at least ``same_part_iou`` (mask IoU) is registered from that one's R alone (one start, the
    ``warm_thresholds`` schedule); any other part runs the full set of starts (identity + PCA, or the frame
    start) with ``max_points`` source points and ``max_iter`` iterations per threshold. Both fast paths use
    ``register_parts(lean=True)`` (normals only on the downsampled target, a seeded subsample).

    The numbers were chosen on the transfer-bench dev seeds only (``transfer-bench --overrides``: dev set, easy
    level, OpenDoor and PullDrawer, 90 scenes x 3 clicks each, the default and the ``icp_rotation`` pipelines):
    with 1500 / 600 / 400 / 250 source points and 30 / 20 / 15 / 10 iterations, every setting's paired
    difference to the full override's trajectory error on the ground-truth clicks had a 95 % interval
    containing 0; 250 x 10 is the cheapest (new-part corrections 41 ms median against 174 ms with 1500 x 30
    at load ~6). A "same part" IoU of 0.8 instead of 0.5 (with 400 x 15) sent more clicks down the new-part
    path; its paired differences also had intervals containing 0 (means +0.14 / -0.16 cm against +0.08 /
    -0.25 with IoU 0.5 for the default pipeline, -0.59 / -0.53 against -0.21 / +0.11 for ``icp_rotation``),
    and the default pipeline decided: 0.5. On the test set the fast path matches the full one for the default
    pipeline but is worse for ``icp_rotation`` on PullDrawer (docs/experiments.md, "Corrections"), so a pipeline with ``rotation="icp"``
    defaults to ``mode="full"``."""

    mode: str = "fast"  # "fast" | "full"
    same_part_iou: float = 0.5  # a part overlapping a registered one this much (mask IoU) is "the same part"
    warm_thresholds: tuple[float, ...] = (0.05, 0.02)  # ICP distance schedule of a warm start (normalised units)
    max_points: int = 250  # source points of a correction's ICP (the full path: 1500)
    max_iter: int = 10  # ICP iterations per threshold of a correction (the full path: 30)

    def __post_init__(self):
        if self.mode not in ("fast", "full"):
            raise ValueError(f"correction mode must be fast or full, got {self.mode!r}")
        if not 0.0 < self.same_part_iou <= 1.0:
            raise ValueError(f"same_part_iou must be in (0, 1], got {self.same_part_iou!r}")
        if self.max_points < 50 or self.max_iter < 1 or not self.warm_thresholds:
            raise ValueError(f"need max_points >= 50, max_iter >= 1 and a warm threshold, got {self}")

    @staticmethod
    def of(spec: "CorrectionSettings | str | None", default: "CorrectionSettings") -> "CorrectionSettings":
        """``spec`` as settings: None = ``default``, "fast" / "full" = the default settings in that mode."""
        if spec is None:
            return default
        if isinstance(spec, CorrectionSettings):
            return spec
        if isinstance(spec, str) and spec in ("fast", "full"):
            return default if default.mode == spec else CorrectionSettings(**{**default.__dict__, "mode": spec})
        raise ValueError(f"correction must be 'fast', 'full' or a CorrectionSettings, got {spec!r}")


class PartRegistry:
    """The part registrations of one transfer chain: the ``transfer()`` that made a result and every override
    made from it share one registry (it is tied to that result's scene and target cloud, so a new scene or a
    new transfer starts an empty one). Keyed by the source entry (id, created) and the target part's pixel
    mask; ``lookup`` returns the registered part of the same source that overlaps the given mask most."""

    def __init__(self, scene: RGBDScene, max_parts: int = 32):
        self.scene = scene
        self.max_parts = max_parts
        self._parts: list[tuple[tuple, np.ndarray, tuple, RegistrationResult]] = []  # key, mask, bbox, reg

    def __len__(self) -> int:
        return len(self._parts)

    def copy(self) -> "PartRegistry":
        out = PartRegistry(self.scene, self.max_parts)
        out._parts = list(self._parts)
        return out

    @staticmethod
    def _bbox(mask: np.ndarray) -> tuple[int, int, int, int] | None:
        rows, cols = np.nonzero(mask.any(axis=1))[0], np.nonzero(mask.any(axis=0))[0]
        if not len(rows):
            return None
        return int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1

    def lookup(self, source_key: tuple, mask: np.ndarray) -> tuple[RegistrationResult | None, float]:
        """(registration, IoU) of the registered part of ``source_key`` overlapping ``mask`` (H, W) most, or
        (None, 0) when none overlaps."""
        bb = self._bbox(mask)
        best, best_iou = None, 0.0
        if bb is None:
            return None, 0.0
        n = int(mask.sum())
        for key, m, b, reg in self._parts:
            if key != source_key or m.shape != mask.shape:
                continue
            r0, r1, c0, c1 = max(bb[0], b[0]), min(bb[1], b[1]), max(bb[2], b[2]), min(bb[3], b[3])
            if r0 >= r1 or c0 >= c1:
                continue
            inter = int(np.count_nonzero(mask[r0:r1, c0:c1] & m[r0:r1, c0:c1]))
            iou = inter / float(n + int(m.sum()) - inter)
            if iou > best_iou:
                best, best_iou = reg, iou
        return best, best_iou

    def add(self, source_key: tuple, mask: np.ndarray, reg: RegistrationResult) -> None:
        """Remember ``reg`` for the part ``mask`` of ``source_key`` (an identical mask replaces its entry)."""
        bb = self._bbox(mask)
        if bb is None:
            return
        self._parts = [p for p in self._parts if not (p[0] == source_key and p[2] == bb and np.array_equal(p[1], mask))]
        self._parts.append((source_key, mask.copy(), bb, reg))
        if len(self._parts) > self.max_parts:
            self._parts.pop(0)


@dataclass
class TransferResult:
    task: str
    retrieved: list[Retrieved]  # top-k entries of the task, best first, with cosine scores
    source: MemoryEntry  # the entry the affordance was transferred from
    object_mask: np.ndarray  # (H, W) bool target object mask
    c2d: np.ndarray  # (2,) int (u, v) target contact pixel
    c3d: np.ndarray  # (3,) world target contact point c_T
    c2d_source: np.ndarray  # (2,) (u, v) source contact pixel
    static: StaticResult | None  # details of the static transfer (None after a contact override)
    part_mask: np.ndarray  # (H, W) bool target part pixels
    part_points: np.ndarray  # (M, 3) target part points (world)
    source_part_mask: np.ndarray  # (H, W) bool in the source scene
    source_part_points: np.ndarray  # (M, 3) source part points (world)
    R: np.ndarray  # (3, 3) source -> target part rotation
    fitness: float  # ICP fitness of the kept start
    registration: RegistrationResult
    scale: float  # trajectory scale used (1 unless scale_mode says otherwise)
    tau: np.ndarray  # (N, 3) world target trajectory, tau[0] == c3d
    timings: dict[str, float] = field(default_factory=dict)
    overridden: bool = False
    info: dict[str, Any] = field(default_factory=dict)
    # the part-level choice: True when the runner-up part scored within the pipeline's ambiguity margin;
    # ``candidates`` best first (empty without a part choice, e.g. after an override or without handles)
    ambiguous: bool = False
    candidates: list[PartCandidate] = field(default_factory=list)
    # kept for override()
    scene: RGBDScene | None = field(default=None, repr=False)
    _target_view: DenseView | None = field(default=None, repr=False)
    _target_points: np.ndarray | None = field(default=None, repr=False)
    _target_handles: list | None = field(default=None, repr=False)
    _target_cloud: tuple | None = field(default=None, repr=False)
    _registry: PartRegistry | None = field(default=None, repr=False)  # shared along the override chain

    @property
    def source_id(self) -> str:
        return self.source.id

    def branch(self) -> "TransferResult":
        """This result with its own copy of the part registry: overrides made from the copy neither see nor
        fill the registrations made from the original afterwards (what-if corrections, benchmarks)."""
        from dataclasses import replace

        return replace(self, _registry=None if self._registry is None else self._registry.copy())

    def aligned_source_points(self, points: np.ndarray | None = None) -> np.ndarray:
        """(M, 3) the source part's points (or ``points`` of the source scene) carried onto the target by the
        transfer's rotation about the contacts: where the registration put the source part."""
        q = np.asarray(self.source_part_points if points is None else points, float).reshape(-1, 3)
        return (q - np.asarray(self.source.contact, float)) @ np.asarray(self.R, float).T + np.asarray(self.c3d, float)

    def handle_axis(self, max_dist: float = HANDLE_AXIS_RADIUS) -> np.ndarray | None:
        """Unit long axis (3,) (world, no sign) of the detected handle bar under the contact (its nearest point
        within ``max_dist`` metres of ``c3d``), or None where no handle is that close (a knob-less part, a
        contact placed away from every bar)."""
        from afford_studio.affordance.static import nearest_handle

        h = nearest_handle(self._target_handles or [], np.asarray(self.c3d, float), max_dist)
        return None if h is None else np.asarray(h.axis, float).reshape(3)

    def motion_text(self) -> str:
        """What the transferred trajectory does, in words (``motion.describe_motion``), and whether its hinge was
        read across a horizontal bar (``dynamic.hinge_across_bar``): a door read wrongly is one to correct."""
        from afford_studio.affordance.motion import describe_motion

        across = (self.info.get("articulation") or {}).get("hinge") == "across_bar"
        why = " (its hinge read across the horizontal bar: the panel is tall, or its bar sits off the middle)"
        return describe_motion(self.tau, self.c3d) + (why if across else "")

    def warnings(self) -> list[str]:
        """What looks wrong with this transfer, to check before using it: an ICP fitness under
        ``LOW_FITNESS``, an aligned source part whose centre lies more than ``FAR_PART_M`` from the target
        part's (the alignment slid onto another surface), or a door hinged across its bar whose bar sits so near
        its panel's middle that the hinge's edge is a guess (``dynamic.SIDE_CLEAR_OFFSET``)."""
        from afford_studio.affordance.dynamic import SIDE_CLEAR_OFFSET

        out = []
        art = self.info.get("articulation") or {}
        if art.get("hinge") == "across_bar" and float(art.get("side_offset", 1.0)) < SIDE_CLEAR_OFFSET:
            out.append(f"the bar sits {100 * float(art['side_offset']):.0f} % off its panel's middle: which edge "
                       "holds the hinge is a guess; check the trajectory's side")
        if float(self.fitness) < LOW_FITNESS:
            out.append(f"ICP fitness {self.fitness:.2f} is low (under {LOW_FITNESS:.2f}): the source part may not "
                       "match this part")
        tgt = np.asarray(self.part_points, float).reshape(-1, 3)
        if len(tgt) and len(self.source_part_points):
            d = float(np.linalg.norm(self.aligned_source_points().mean(0) - tgt.mean(0)))
            if d > FAR_PART_M:
                out.append(f"the aligned source part's centre is {100 * d:.0f} cm from the target part's: the "
                           "alignment may have slid onto another surface")
        return out

    def summary(self) -> dict[str, Any]:
        return {
            "task": self.task, "source": self.source.id, "source_category": self.source.category,
            "retrieved": [(r.id, round(r.score, 4)) for r in self.retrieved],
            "c2d": self.c2d.tolist(), "c3d": self.c3d.tolist(), "fitness": self.fitness, "scale": self.scale,
            "rotation_deg": self.registration.angle_deg, "icp_init": self.registration.init,
            "tau": self.tau.tolist(), "timings": self.timings, "overridden": self.overridden,
            "ambiguous": self.ambiguous, "candidates": [c.to_dict() for c in self.candidates],
            "warnings": self.warnings(),
            "articulation": {k: v for k, v in (self.info.get("articulation") or {}).items()
                             if isinstance(v, (bool, int, float, str))},
            "part_choice": {k: (v if k != "margin" or np.isfinite(v) else None)
                            for k, v in self.info.get("part_choice", {}).items()},
        }


class _LRU(OrderedDict):
    def __init__(self, n: int):
        super().__init__()
        self.n = n

    def get_or(self, key, fn):
        if key in self:
            self.move_to_end(key)
            return self[key]
        v = fn()
        self[key] = v
        if len(self) > self.n:
            self.popitem(last=False)
        return v


# legacy handle choice (part_choice="legacy"): feature score + panel-layout similarity + spatial prior
DEFAULT_HANDLE_CUES: dict[str, float] = {"w_world": 1.0, "w_layout": 1.0}
# part-level choice (part_choice="parts"): weights of the feature, description and spatial-prior terms
# (tuned on the transfer-bench dev set only, see bench.py: on 80 dev scenes of the objects where the choice
# is hard -- ovens, refrigerators, twin-drawer cabinets -- 1/1/1 put 15 on the wrong part, 0.5/1/2 10;
# the description cue weights parts.DESCRIPTION_WEIGHTS were set on dev likewise)
DEFAULT_PART_WEIGHTS: dict[str, float] = {"feature": 0.5, "describe": 1.0, "world": 2.0}
# structural choice (part_choice="structure", the default): weight of the dense-feature term beside the
# structural similarity to the chosen source's part (``structure.STRUCTURE_WEIGHTS`` for the cues); chosen on
# the transfer-bench dev seeds only (bench.py, docs/results)
STRUCTURE_FEATURE_WEIGHT = 0.25
PART_CHOICES = ("structure", "parts", "feature", "legacy")


def task_part_kind(task: str) -> str | None:
    """The part kind ("door" | "drawer") a registered task manipulates; None for a task the registry does not
    know (a memory may hold entries of a user's own task), which leaves the placement prior ungated."""
    try:
        return get_task(task).kind
    except (KeyError, ValueError):
        return None


class TransferPipeline:
    """Loads the models once; ``transfer()`` and ``override()`` reuse them.

    memory: the ``AffordanceMemory`` (or pass one per call).
    encoder: global appearance encoder: an object or a spec ("effnet-lite0", "clip:<weights>[@model]");
        default ``$AFFORD_STUDIO_ENCODER`` or EfficientNet-Lite0.
    featurizer: dense features for static transfer: an object or a spec ("xfeat,effnet",
        "dinov2:<weights>,xfeat"); default ``$AFFORD_STUDIO_DENSE`` or XFeat + EfficientNet-Lite0 stride 8/16.
    segmenter: object segmenter (default: scene mask if present, else geometric).
    part_segmenter: promptable part segmenter (default geometric front face + handle).
    refine: snap the matched contact onto the nearest handle-like protrusion.
    rotation: "frame" (default): R aligns the source and target handle frames (handle axis, panel normal),
        the sign chosen so the door hinge lies on the panel's far side from the handle, with ICP refinement
        reported; "icp": the paper's R from point-to-plane ICP of the part clouds. Falls back to ICP where a
        part has no detected handle.
    scale_mode: "arc" (default): door arcs are rebuilt about the target hinge (radius from the target panel);
        "none": tau_T = c_T + R (tau_S - c_S) (the paper); "part": scaled by the part-radius ratio (release).
    top_k: retrieved entries; ``source_rule``: "top1" (paper) or "vote" (category vote among the top-k with the
    best-scoring entry of the winning category).
    handle_cues: weights of the handle-choice cues of ``static.HandleRefiner`` (default ``DEFAULT_HANDLE_CUES``;
        ``{}`` = feature score only).
    vote_k: the handle is chosen on the mean score map of the top ``vote_k`` retrieved sources (1 = the chosen
        source only; the structural choice always uses the chosen source alone).
    part_choice: "structure" (default, or ``$AFFORD_STUDIO_PART_CHOICE``: the target part in the same place of its object's structure as the
        chosen source's part, ``structure`` module), "parts" (part descriptions voted over the top ``vote_k``
        sources plus the demonstrations' spatial prior in the robot's frame: moves with what else the memory
        holds and where the object stands), "feature" (the handle of the best dense match), "legacy".
    structure_weights / structure_feature / tie_break: the structural choice's cue weights
        (``structure.STRUCTURE_WEIGHTS``), dense-feature weight (``STRUCTURE_FEATURE_WEIGHT``) and how mirror
        twins are told apart ("front": nearest the robot's forward axis; "score").
    placement: weight of the task-placement prior of the structural choice (``structure.PLACEMENT_WEIGHT`` by
        default; 0 = the structure and the features alone). placement_gate: for door tasks, no prior for
        candidates whose handle sits near the middle of its panel (``structure.DOOR_PRIOR_MIN_DOORNESS``; off by
        default, ``structure.PLACEMENT_GATE_DEFAULT``).
    partial_bar: where the contact goes when the source's detected handle bar is only a piece of its handle
        (an end hidden behind an occluder, or the contact off the bar: ``static.source_bar_relative``):
        "center" (default) the middle of the target's bar, "relative" the seen piece's fraction (the earlier
        rule). A wholly seen source bar is placed the same way under both.
    correction: how ``override()`` registers the parts after a correction: a ``CorrectionSettings``, "fast"
        or "full" (the first transfer's registration); default "fast" with ``rotation="frame"``, "full" with
        "icp"; a call's ``correction=`` overrides it.
    """

    def __init__(self, memory: AffordanceMemory | None = None, encoder: GlobalEncoder | str | None = None,
                 featurizer: DenseFeaturizer | str | None = None, segmenter: ObjectSegmenter | None = None,
                 part_segmenter: PartSegmenter | None = None, refine: bool = True, rotation: str = "frame",
                 scale_mode: str = "arc", top_k: int = 5, icp_inits: tuple[str, ...] = ("identity", "pca"),
                 source_rule: str = "top1", position_prior: float = 0.0, cache_size: int = 64,
                 handle_cues: dict[str, float] | None = None, vote_k: int = 3, part_choice: str | None = None,
                 part_weights: dict[str, float] | None = None, describe_weights: dict[str, float] | None = None,
                 ambiguity_margin: float = 0.05, correction: CorrectionSettings | str | None = None,
                 structure_weights: dict[str, float] | None = None, structure_feature: float | None = None,
                 tie_break: str = "front", placement: float | None = None, placement_gate: bool | None = None,
                 partial_bar: str = "center"):
        # the fast correction path by default where the handle frame sets R (validated on dev and test); with
        # rotation="icp" the full one (the fast path was worse on PullDrawer's test set there, docs/experiments.md)
        self.correction = CorrectionSettings.of(
            correction, CorrectionSettings(mode="fast" if rotation == "frame" else "full"))
        self.memory = memory
        self.encoder = make_global_encoder(encoder) if (encoder is None or isinstance(encoder, str)) else encoder
        from afford_studio.affordance.static import HandleRefiner

        if featurizer is None or isinstance(featurizer, str):
            featurizer = make_featurizer(featurizer)
        if part_choice is None:  # the default, or $AFFORD_STUDIO_PART_CHOICE (how evaluations reproduce older rows)
            import os

            part_choice = os.environ.get("AFFORD_STUDIO_PART_CHOICE", "structure")
        if part_choice not in PART_CHOICES:
            raise ValueError(f"part_choice must be one of {', '.join(PART_CHOICES)}, got {part_choice!r}")
        self.part_choice = part_choice
        if part_choice == "structure":
            wf = STRUCTURE_FEATURE_WEIGHT if structure_feature is None else float(structure_feature)
            from afford_studio.affordance.structure import (DOOR_PRIOR_MIN_DOORNESS, PLACEMENT_GATE_DEFAULT,
                                                            PLACEMENT_SIGMA, PLACEMENT_WEIGHT)

            placement_gate = PLACEMENT_GATE_DEFAULT if placement_gate is None else bool(placement_gate)

            wp = PLACEMENT_WEIGHT if placement is None else float(placement)
            refiner = HandleRefiner(select="structure", w_feature=wf, structure_weights=structure_weights,
                                    ambiguity_margin=ambiguity_margin, tie_break=tie_break, w_placement=wp,
                                    placement_sigma=PLACEMENT_SIGMA,
                                    door_min_doorness=DOOR_PRIOR_MIN_DOORNESS if placement_gate else 0.0)
        elif part_choice == "parts":
            pw = {**DEFAULT_PART_WEIGHTS, **(part_weights or {})}
            refiner = HandleRefiner(select="parts", w_feature=pw["feature"], w_describe=pw["describe"],
                                    w_world=pw["world"], describe_weights=describe_weights,
                                    ambiguity_margin=ambiguity_margin)
        elif part_choice == "feature":  # the handle holding the best feature match, no other cue
            refiner = HandleRefiner(select="score")
        else:
            refiner = HandleRefiner(select="score", **(DEFAULT_HANDLE_CUES if handle_cues is None else handle_cues))
        from afford_studio.affordance.static import check_partial_bar

        refiner.partial_bar = check_partial_bar(partial_bar)
        self.static = StaticTransfer(featurizer, refiner=refiner if refine else None, position_prior=position_prior)
        self.segmenter = segmenter or AutoSegmenter()
        self.part_segmenter = part_segmenter or GeometricPartSegmenter()
        if scale_mode not in ("none", "part", "arc"):
            raise ValueError(f"scale_mode must be none, part or arc, got {scale_mode!r}")
        if rotation not in ("frame", "icp"):
            raise ValueError(f"rotation must be frame or icp, got {rotation!r}")
        self.scale_mode = scale_mode
        self.rotation = rotation
        self.top_k = top_k
        self.icp_inits = tuple(icp_inits)
        self.source_rule = source_rule
        self.vote_k = vote_k
        self._views = _LRU(cache_size)  # entry id -> DenseView of the source crop
        self._parts = _LRU(cache_size)  # entry id -> PartSegmentation of the source part
        self._descs = _LRU(cache_size)  # entry id -> PartDescription of the source part (or None)

    def describe(self) -> dict[str, Any]:
        """The pipeline's settings (what a benchmark records)."""
        ref = self.static.refiner
        return {"rotation": self.rotation, "scale_mode": self.scale_mode, "refine": ref is not None,
                "correction": dict(self.correction.__dict__),
                "part_choice": self.part_choice, "encoder": self.encoder.name, "dense": self.static.featurizer.name,
                "vote_k": self.vote_k, "top_k": self.top_k, "refiner": None if ref is None else ref.settings()}

    # ------------------------------------------------------------------ cached source data
    def source_view(self, e: MemoryEntry) -> DenseView:
        return self._views.get_or((e.id, e.created), lambda: self.static.view(e.scene, e.mask))

    def source_part(self, e: MemoryEntry) -> PartSegmentation:
        def make():
            sc = e.scene
            hs = detect_handles(sc.point_cloud(e.mask), sc.cam_to_world[:3, 3])
            return self.part_segmenter(sc, e.mask, e.contact, handles=hs)

        return self._parts.get_or((e.id, e.created), make)

    def source_front(self, e: MemoryEntry):
        """(``PartDescription`` of every detected part of the entry's object, index of the part its contact lies
        on), or None without a handle within 6 cm of the contact."""
        def make():
            from afford_studio.affordance.parts import describe_parts

            sc = e.scene
            pts = sc.point_cloud(e.mask)
            hs = detect_handles(pts, sc.cam_to_world[:3, 3])
            if not hs:
                return None
            d = [float(np.min(np.linalg.norm(h.points - e.contact, axis=1))) for h in hs]
            k = int(np.argmin(d))
            if d[k] > 0.06:
                return None
            return describe_parts(sc, e.mask, hs, pts), k

        return self._descs.get_or((e.id, e.created), make)

    def source_description(self, e: MemoryEntry):
        """``PartDescription`` of the part the entry's contact lies on (None without a handle near it)."""
        f = self.source_front(e)
        return None if f is None else f[0][f[1]]

    def _front_of(self, e: MemoryEntry):
        f = self.source_front(e) if self.part_choice == "structure" else None
        return None if f is None else f[0]

    def _task_contacts(self, memory: AffordanceMemory, task: str) -> np.ndarray | None:
        """Contacts of the memory's entries of ``task`` (the demonstrations' spatial prior)."""
        c = [e.contact for e in memory.by_task(task)]
        return np.asarray(c) if c else None

    def warm_up(self, memory: AffordanceMemory | None = None, task: str | None = None) -> None:
        """Compute retrieval features (and cache nothing else); call once after loading."""
        memory = memory or self.memory
        if memory is not None:
            memory.features(self.encoder, task)

    # ------------------------------------------------------------------ main entry
    def transfer(self, scene: RGBDScene, task: str, memory: AffordanceMemory | None = None, k: int | None = None,
                 source: str | MemoryEntry | None = None, object_mask: np.ndarray | None = None,
                 exclude: set[str] | None = None, refine: bool | None = None,
                 part: "str | PartDesignation | None" = None) -> TransferResult:
        """Retrieve, transfer the contact point (static) and the trajectory (dynamic) into ``scene``.

        ``source`` forces the source entry (id or entry); ``exclude`` drops entry ids from retrieval;
        ``object_mask`` overrides the segmenter; ``refine`` overrides the handle refinement; ``part``
        designates the target part by its structure ("top drawer", "left door", "row 2 column 1": see
        ``structure.parse_designation``; needs the structural choice)."""
        designation = self._designation(part)
        with torch_threads():
            return self._transfer(scene, task, memory, k, source, object_mask, exclude, refine, designation)

    def _designation(self, part):
        if part is None:
            return None
        from afford_studio.errors import UsageError

        if self.part_choice != "structure" or self.static.refiner is None:
            raise UsageError("part", "a part designation needs the structural part choice (part_choice='structure', "
                                     f"refine on); this pipeline has part_choice={self.part_choice!r}")
        if isinstance(part, PartDesignation):
            return part
        try:
            return parse_designation(part)
        except ValueError as exc:
            raise UsageError("part", str(exc)) from None

    def _transfer(self, scene, task, memory, k, source, object_mask, exclude, refine, designation=None) -> TransferResult:
        memory = memory or self.memory
        if memory is None:
            raise ValueError("no memory: pass memory= to the pipeline or the call")
        tm: dict[str, float] = {}
        t0 = time.perf_counter()
        mask = object_mask.astype(bool) if object_mask is not None else self.segmenter(scene)
        t1 = time.perf_counter()
        tm["segment"] = t1 - t0
        z = embed_scene(self.encoder, scene.color, mask)
        t2 = time.perf_counter()
        tm["embed"] = t2 - t1
        retrieved = retrieve(memory, task, z, self.encoder, k=k or self.top_k, exclude=exclude)
        if source is not None:
            src = memory[source] if isinstance(source, str) else source
        else:
            src = self._choose_source(retrieved)
        t3 = time.perf_counter()
        tm["retrieve"] = t3 - t2
        tgt_view = self.static.view(scene, mask)
        tgt_points, _, tgt_pix = scene.point_cloud(mask, with_color=True)
        tgt_handles = detect_handles(tgt_points, scene.cam_to_world[:3, 3]) if self.static.refiner is not None else None
        src_view = None
        for cand in [src] + [r.entry for r in retrieved if r.entry is not src]:
            try:
                src_view = self.source_view(cand)
                src = cand
                break
            except EntryUnreadable as exc:  # skip an entry whose scene is broken, with the warning
                memory.skip(cand.id, exc.path, exc.problem)
        if src_view is None:
            raise RuntimeError("no retrieved entry has a readable source scene")
        sp = self.source_part(src)
        parts_mode = self.part_choice in ("parts", "structure")
        votes, vote_parts = [], [sp]
        descs = [self.source_description(src)] if parts_mode else []
        if self.vote_k > 1 and self.part_choice != "structure":  # the structural choice uses the chosen source alone
            for r in retrieved[: self.vote_k]:
                if r.entry is src:
                    continue
                try:
                    votes.append((self.source_view(r.entry), r.entry.scene.world_to_pixel(r.entry.contact)))
                    if parts_mode:
                        descs.append(self.source_description(r.entry))
                    else:
                        vote_parts.append(self.source_part(r.entry))
                except EntryUnreadable:
                    pass
        st = self.static.transfer(src.scene, src.mask, src.contact, scene, mask, src_view=src_view,
                                  tgt_view=tgt_view, tgt_points=tgt_points, tgt_handles=tgt_handles or [],
                                  src_part=sp, refine=refine, prior_contacts=self._task_contacts(memory, task),
                                  vote_sources=votes, vote_parts=vote_parts, src_descs=descs,
                                  designation=designation, src_front=self._front_of(src),
                                  task_kind=task_part_kind(task))
        t4 = time.perf_counter()
        tm["static"] = t4 - t3
        res = self._dynamic(scene, task, retrieved, src, mask, st.c3d, st.c2d, tm, tgt_handles, (tgt_points, tgt_pix),
                            registry=PartRegistry(scene))
        res.static = st
        self._attach_candidates(res, scene, st)
        res._target_view, res._target_points, res._target_handles = tgt_view, tgt_points, tgt_handles
        res._target_cloud = (tgt_points, tgt_pix)
        res.timings["total"] = time.perf_counter() - t0
        return res

    @staticmethod
    def _attach_candidates(res: TransferResult, scene: RGBDScene, st: StaticResult | None) -> None:
        info = st.refine_info if st is not None else {}
        if "chosen" not in info:
            return
        per = info["handle_scores"]  # "order" and "chosen" index this list; "index" is the handle's
        res.candidates = [PartCandidate(part_id=int(per[i]["index"]), score=float(per[i]["total"]),
                                        contact=np.asarray(per[i]["contact"]),
                                        pixel=scene.world_to_pixel(np.asarray(per[i]["contact"])),
                                        description=per[i]["description"],
                                        terms={k: per[i][k] for k in ("feature", "describe", "world", "structure",
                                                                      "placement", "distances") if k in per[i]})
                          for i in info["order"]]
        res.ambiguous = bool(info["ambiguous"])
        res.info["part_choice"] = {"margin": info["margin"], "ambiguous": res.ambiguous,
                                   "chosen": int(per[info["chosen"]]["index"])}
        for key in ("source_description", "source_front", "designation", "exact_front", "mirror", "tie"):
            if info.get(key) is not None:
                res.info["part_choice"][key] = info[key]

    def _choose_source(self, retrieved: list[Retrieved]) -> MemoryEntry:
        if self.source_rule == "vote" and len(retrieved) > 1:
            votes: dict[str, float] = {}
            for r in retrieved:
                votes[r.entry.category] = votes.get(r.entry.category, 0.0) + r.score
            cat = max(votes, key=votes.get)
            return next(r.entry for r in retrieved if r.entry.category == cat)
        return retrieved[0].entry

    def _dynamic(self, scene: RGBDScene, task: str, retrieved, src: MemoryEntry, mask: np.ndarray,
                 c3d: np.ndarray, c2d: np.ndarray, tm: dict[str, float],
                 tgt_handles: list[Handle] | None = None, cloud=None, registry: PartRegistry | None = None,
                 correction: CorrectionSettings | None = None) -> TransferResult:
        """Part segmentation, registration and trajectory for the contact ``c3d``. ``correction`` None: the
        full registration (a first transfer); else the correction's (see ``CorrectionSettings``).
        ``registry`` receives the registration (and, for a fast correction, is looked up first)."""
        t0 = time.perf_counter()
        sp = self.source_part(src)
        if cloud is None:
            w, _, px = scene.point_cloud(mask, with_color=True)
            cloud = (w, px)
        if tgt_handles is None:
            tgt_handles = detect_handles(cloud[0], scene.cam_to_world[:3, 3])
        tp = self.part_segmenter(scene, mask, c3d, handles=tgt_handles, cloud=cloud)
        t1 = time.perf_counter()
        tm["parts"] = t1 - t0
        info: dict[str, Any] = {"source_part": sp.info, "target_part": tp.info}
        use_frame = self.rotation == "frame" and sp.frame is not None and tp.frame is not None
        extra = []
        if use_frame:
            shape = None  # a horizontal bar's panel as the part description measures it: which way it turns
            if tp.handle is not None and abs(tp.frame[2, 0]) < HORIZONTAL_BAR_Z:
                shape = description_extents(scene, mask, tp.handle, tgt_handles)
            tau, R_f, s, ainfo = articulated_transfer(src.trajectory, src.contact, sp.frame, c3d, tp.frame,
                                                      tp.extents, mode="arc" if self.scale_mode == "arc" else "rigid",
                                                      tgt_shape=shape)
            if tp.handle is not None and tp.handle.plane is not None:
                # how far the bar's front stands off its panel: the room behind it plus its depth, the room a
                # finger reaching behind the bar needs (docs/results/floor-slip/)
                ainfo["bar_standoff"] = round(float(np.max(np.abs(tp.handle.plane.height(tp.handle.points)))), 4)
            info["articulation"] = ainfo
            extra = [("frame", R_f)]
        inits = ("identity",) if use_frame else self.icp_inits
        reg, info["registration"] = self._register(sp, tp, src, inits, extra, registry, correction)
        t2 = time.perf_counter()
        tm["icp"] = t2 - t1
        if use_frame:
            R = R_f
            if self.scale_mode == "part":
                s = reg.scale_ratio
                tau = transfer_trajectory(src.trajectory, src.contact, c3d, R, s)
            info["rotation"] = "frame"
        else:
            R = reg.R
            if self.scale_mode == "part":
                s = reg.scale_ratio
            elif self.scale_mode == "arc":
                s, info["arc"] = arc_scale(src.trajectory, src.contact, R, c3d, tp.points)
            else:
                s = 1.0
            tau = transfer_trajectory(src.trajectory, src.contact, c3d, R, s)
            info["rotation"] = "icp"
        tm["trajectory"] = time.perf_counter() - t2
        return TransferResult(task=task, retrieved=retrieved, source=src, object_mask=mask, c2d=np.asarray(c2d),
                              c3d=np.asarray(c3d, dtype=np.float64),
                              c2d_source=src.scene.world_to_pixel(src.contact), static=None,
                              part_mask=tp.mask, part_points=tp.points, source_part_mask=sp.mask,
                              source_part_points=sp.points, R=R, fitness=reg.fitness, registration=reg,
                              scale=float(s), tau=tau, timings=tm, info=info, scene=scene, _registry=registry)

    @staticmethod
    def _register(sp: PartSegmentation, tp: PartSegmentation, src: MemoryEntry, inits: tuple[str, ...], extra: list,
                  registry: PartRegistry | None, corr: CorrectionSettings | None) -> tuple[RegistrationResult, dict]:
        """The source -> target part registration and how it was found ("full", "reused", "warm", "new part")."""
        key = (src.id, src.created)
        how: dict[str, Any] = {"path": "full"}
        reg = None
        if corr is not None and corr.mode == "fast" and registry is not None:
            hit, iou = registry.lookup(key, tp.mask)
            how["iou"] = round(iou, 4)
            if hit is not None and iou >= 1.0:  # the same part as before: the same registration
                reg, how["path"] = hit, "reused"
            elif hit is not None and iou >= corr.same_part_iou:  # nearly the same part: start from its R
                warm = [(f"warm:{hit.init.removeprefix('warm:')}", hit.R)]
                reg = register_parts(sp.points, tp.points, inits=(), extra_starts=warm,
                                     thresholds=corr.warm_thresholds, max_iter=corr.max_iter,
                                     max_points=corr.max_points, lean=True)
                how["path"] = "warm"
            else:
                reg = register_parts(sp.points, tp.points, inits=inits, extra_starts=extra, max_iter=corr.max_iter,
                                     max_points=corr.max_points, lean=True)
                how["path"] = "new part"
        if reg is None:
            reg = register_parts(sp.points, tp.points, inits=inits, extra_starts=extra)
        if registry is not None:
            registry.add(key, tp.mask, reg)
        return reg, how

    # ------------------------------------------------------------------ manual override
    def override(self, result: TransferResult, contact: np.ndarray | None = None,
                 pixel: tuple[float, float] | None = None, source: str | MemoryEntry | None = None,
                 memory: AffordanceMemory | None = None,
                 correction: CorrectionSettings | str | None = None) -> TransferResult:
        """Recompute what depends on a user correction: a 3D ``contact`` or a target ``pixel`` (u, v), and/or a
        different ``source`` entry. With a new source and no new contact, the static match is redone against the
        cached target features. ``correction``: how the parts are registered (``CorrectionSettings``, "fast"
        or "full"; default the pipeline's); the result's ``info["registration"]["path"]`` says which way."""
        corr = CorrectionSettings.of(correction, self.correction)
        with torch_threads():
            return self._override(result, contact, pixel, source, memory, corr)

    def _override(self, result, contact, pixel, source, memory, corr: CorrectionSettings) -> TransferResult:
        memory = memory or self.memory
        scene = result.scene
        if scene is None:
            raise ValueError("the result does not carry its scene")
        tm: dict[str, float] = {}
        t0 = time.perf_counter()
        src = result.source
        if source is not None:
            src = (memory[source] if isinstance(source, str) else source)
        st = None
        if pixel is not None:
            u, v = float(pixel[0]), float(pixel[1])
            valid = result.object_mask & (scene.depth > 0)
            hit = nearest_mask_pixel(valid, v, u, self.static.snap_px) or nearest_mask_pixel(scene.depth > 0, v, u, 1e4)
            if hit is None:
                raise ValueError("no valid depth near the pixel")
            c3d = scene.pixel_to_world(*hit)
            c2d = np.array([hit[1], hit[0]])
        elif contact is not None:
            c3d = np.asarray(contact, dtype=np.float64).reshape(3)
            c2d = np.round(scene.world_to_pixel(c3d)).astype(int)
        elif source is not None:
            st = self.static.transfer(src.scene, src.mask, src.contact, scene, result.object_mask,
                                      src_view=self.source_view(src), tgt_view=result._target_view,
                                      tgt_points=result._target_points, tgt_handles=result._target_handles,
                                      src_part=self.source_part(src),
                                      prior_contacts=self._task_contacts(memory, result.task),
                                      src_descs=[self.source_description(src)]
                                      if self.part_choice in ("parts", "structure") else None,
                                      src_front=self._front_of(src), task_kind=task_part_kind(result.task))
            c3d, c2d = st.c3d, st.c2d
        else:
            raise ValueError("give contact=, pixel= or source=")
        tm["static"] = time.perf_counter() - t0
        registry = result._registry
        if registry is None or registry.scene is not scene:  # a result made without one (or moved to another scene)
            registry = result._registry = PartRegistry(scene)
        res = self._dynamic(scene, result.task, result.retrieved, src, result.object_mask, c3d, c2d, tm,
                            result._target_handles, result._target_cloud, registry=registry, correction=corr)
        res.static = st
        self._attach_candidates(res, scene, st)
        res.overridden = True
        res._target_view, res._target_points = result._target_view, result._target_points
        res._target_handles, res._target_cloud = result._target_handles, result._target_cloud
        res.timings["total"] = time.perf_counter() - t0
        return res
