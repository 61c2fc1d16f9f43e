"""Static affordance transfer (where): dense feature matching of the source contact pixel into the target.

1. Source and target object crops (square, on white) -> fused dense feature maps (``DenseFeaturizer``).
2. The source contact pixel (projection of c_S) picks a source feature; its cosine similarity with every
   target crop pixel (bilinearly upsampled) is maximised inside the target mask -> c2D_T.
   (Paper/release: argmax over the image, snapped to the nearest mask pixel within 50 px when it falls off the
   mask; ``restrict_to_mask=False`` reproduces that.) An optional position prior adds a Gaussian bonus for the
   same relative position inside the object's bounding box.
3. c2D_T is back-projected with the target depth -> c3D_T (nearest valid mask pixel within ``snap_px``).
4. Part-level choice + refinement (``HandleRefiner``, on by default). The default, ``select="structure"``
   (``structure`` module), describes every candidate handle's part by its place in its object's front (slot,
   kind, hinge, orientation, size, position, height) and takes the one most like the chosen source's part,
   the dense match a small extra term; mirror twins are one role, broken by the task's placement; a
   designation ("top drawer") restricts the candidates. The earlier rule, ``select="parts"``: the object's
   handle-like protrusions are detected (``geometry.detect_handles``); each is a candidate movable part,
   described by ``parts.describe_parts`` (kind door/drawer from where the handle sits on its panel, hinge
   side, row/column rank in the front's layout, normalised position in the object's front box, panel size).
   Every candidate is scored against each of the top retrieved sources (the vote): best dense-feature
   similarity over the candidate's handle pixels (that source's map) + similarity of its description to the
   source part's; the mean over the sources plus the demonstrations' spatial prior (where the memory's
   contacts of the task lie, in the robot's frame) ranks the candidates. Inside the chosen handle, its
   best-matching point picks the side and the contact moves onto the handle's outward face at the source
   contact's position relative to its own handle (``place="relative"``: the middle stays the middle; when the
   source's bar is only partly seen -- an end hidden behind an occluder, or the contact off it -- the middle,
   ``source_bar_relative``), or at the projection of the match (``"project"``) or the face centre
   (``"center"``). A runner-up within
   ``ambiguity_margin`` marks the result ``ambiguous`` (the pipeline lists the candidates with scores).
   ``select="score"`` is the naive choice (the handle holding the best feature match, optionally with the
   earlier layout / axis / world cues), ``"nearest"`` the handle nearest the match.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from afford_studio.affordance.geometry import Handle, detect_handles
from afford_studio.perception.features import Crop, DenseFeaturizer, make_crop, sample_feature, similarity_map
from afford_studio.perception.rgbd import RGBDScene


class StaticTransferError(RuntimeError):
    pass


@dataclass
class DenseView:
    """Dense features of one object crop."""

    fmap: torch.Tensor  # (C, G, G)
    crop: Crop
    crop_mask: np.ndarray  # (S, S) bool: object pixels in the crop


def dense_view(featurizer: DenseFeaturizer, color: np.ndarray, mask: np.ndarray) -> DenseView:
    import cv2

    img, crop = make_crop(color, mask, size=featurizer.crop_size)
    s = crop.scale
    A = np.array([[s, 0, (0.5 - crop.u0) * s - 0.5], [0, s, (0.5 - crop.v0) * s - 0.5]])
    cm = cv2.warpAffine(mask.astype(np.uint8), A, (crop.size, crop.size), flags=cv2.INTER_NEAREST) > 0
    return DenseView(featurizer(img), crop, cm)


def nearest_mask_pixel(mask: np.ndarray, v: float, u: float, max_px: float) -> tuple[int, int] | None:
    """The mask pixel nearest (v, u) within ``max_px``; None when there is none."""
    H, W = mask.shape
    vi, ui = int(round(v)), int(round(u))
    if 0 <= vi < H and 0 <= ui < W and mask[vi, ui]:
        return vi, ui
    r = int(np.ceil(max_px))
    v0, v1, u0, u1 = max(vi - r, 0), min(vi + r + 1, H), max(ui - r, 0), min(ui + r + 1, W)
    if v0 >= v1 or u0 >= u1:
        return None
    vs, us = np.nonzero(mask[v0:v1, u0:u1])
    if len(vs) == 0:
        return None
    d2 = (vs + v0 - v) ** 2 + (us + u0 - u) ** 2
    k = int(np.argmin(d2))
    if d2[k] > max_px ** 2:
        return None
    return int(vs[k] + v0), int(us[k] + u0)


@dataclass
class StaticResult:
    c2d_source: np.ndarray  # (2,) (u, v) source contact pixel
    c2d_match: np.ndarray  # (2,) (u, v) feature argmax in the target image (before snapping)
    c2d: np.ndarray  # (2,) (u, v) int target contact pixel (of the final contact)
    c3d_match: np.ndarray  # (3,) back-projected match (before refinement)
    c3d: np.ndarray  # (3,) final target contact point
    score: float  # cosine similarity at the match
    refined: bool = False
    handle: Handle | None = None  # the target handle the contact sits on (refined only)
    refine_info: dict = field(default_factory=dict)


def score_map(src: DenseView, src_uv: np.ndarray, tgt: DenseView, position_prior: float = 0.0,
              prior_sigma: float = 0.15) -> tuple[np.ndarray, np.ndarray]:
    """(similarity map, score map with the position prior), both (S, S) over the target crop."""
    xy = src.crop.to_crop(np.asarray(src_uv, dtype=np.float64))
    q = sample_feature(src.fmap, xy, src.crop.size)
    sim = similarity_map(tgt.fmap, q, tgt.crop.size)
    if position_prior <= 0:
        return sim, sim
    sv, su = np.nonzero(src.crop_mask)
    tv, tu = np.nonzero(tgt.crop_mask)
    if not len(sv) or not len(tv):
        return sim, sim
    rel = np.array([(xy[0] - su.min()) / max(np.ptp(su), 1), (xy[1] - sv.min()) / max(np.ptp(sv), 1)])
    S = tgt.crop.size
    ru = (np.arange(S) - tu.min()) / max(np.ptp(tu), 1)
    rv = (np.arange(S) - tv.min()) / max(np.ptp(tv), 1)
    prior = np.exp(-0.5 * ((rv[:, None] - rel[1]) ** 2 + (ru[None, :] - rel[0]) ** 2) / prior_sigma ** 2)
    return sim, sim + position_prior * prior


def argmax_pixel(scores: np.ndarray, tgt: DenseView, restrict_to_mask: bool = True) -> tuple[np.ndarray, tuple[int, int]]:
    """Target image (u, v) of the best crop pixel (inside the crop mask when asked) and its crop (y, x)."""
    if restrict_to_mask and tgt.crop_mask.any():
        scores = np.where(tgt.crop_mask, scores, -np.inf)
    k = int(np.argmax(scores))
    y, x = divmod(k, tgt.crop.size)
    return tgt.crop.to_image(np.array([x, y], dtype=np.float64)), (y, x)


def match_pixel(src: DenseView, src_uv: np.ndarray, tgt: DenseView, restrict_to_mask: bool = True,
                position_prior: float = 0.0) -> tuple[np.ndarray, float]:
    """Target image pixel (u, v) of highest cosine similarity with the source feature at ``src_uv``."""
    sim, sc = score_map(src, src_uv, tgt, position_prior)
    uv, (y, x) = argmax_pixel(sc, tgt, restrict_to_mask)
    return uv, float(sim[y, x])


def handle_relative(h: Handle, p: np.ndarray) -> float:
    """Position of ``p`` along the handle's face line, in units of the handle length (0 = middle)."""
    return float((np.asarray(p) - h.face_center) @ h.axis) / max(h.length, 1e-6)


# A bar's end counts as hidden when, just beyond it along the bar (HIDDEN_END_PROBE metres past the end), at
# least HIDDEN_END_FRACTION of the probed pixels show something outside the object's mask that lies more than
# OCCLUDER_MARGIN nearer the camera than the bar would there: an occluder in front of the handle's continuation
# (the robot's gripper over the handle of a pulled-out drawer), not the background or the object's own edge.
HIDDEN_END_PROBE = (0.006, 0.03)
HIDDEN_END_FRACTION = 0.5
OCCLUDER_MARGIN = 0.02
# |handle_relative| above this: the source contact lies off the detected bar, which is then only a piece of
# the handle (a contact on a handle lies within the bar: |rel| <= 0.5 up to the detection's few millimetres)
OFF_BAR_REL = 0.6
PARTIAL_BAR_RULES = ("center", "relative")


def check_partial_bar(rule: str) -> str:
    """``rule`` if it is one of ``PARTIAL_BAR_RULES``, else ValueError naming the choices."""
    if rule not in PARTIAL_BAR_RULES:
        raise ValueError(f"partial_bar must be one of {', '.join(PARTIAL_BAR_RULES)}, got {rule!r}")
    return rule


def hidden_ends(scene: RGBDScene, mask: np.ndarray, h: Handle, probe: tuple[float, float] = HIDDEN_END_PROBE,
                margin: float = OCCLUDER_MARGIN, fraction: float = HIDDEN_END_FRACTION) -> list[str]:
    """Which ends of the detected bar ``h`` ("+" along ``h.axis``, "-") are hidden behind an occluder (see
    ``HIDDEN_END_PROBE``): there the bar may go on unseen, so its detected length and centre are not the
    handle's."""
    R, t = scene.cam_to_world[:3, :3], scene.cam_to_world[:3, 3]
    ts = np.arange(probe[0], probe[1], 0.003)
    H, W = scene.depth.shape
    m = np.asarray(mask, dtype=bool)
    out = []
    for name, s in (("+", 1.0), ("-", -1.0)):
        P = h.face_center + s * (h.length / 2 + ts)[:, None] * h.axis
        z = ((P - t) @ R)[:, 2]  # the bar's continuation's depth along the optical axis
        uv = np.round(scene.world_to_pixel(P)).astype(int)
        ok = (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
        occ = np.zeros(len(ts), dtype=bool)
        u, v = uv[ok, 0], uv[ok, 1]
        d = scene.depth[v, u]
        occ[ok] = ~m[v, u] & (d > 0) & (d < z[ok] - margin)
        if len(ts) and float(occ.mean()) >= fraction:
            out.append(name)
    return out


def source_bar_relative(src_scene: RGBDScene, src_mask: np.ndarray, h: Handle, c_src: np.ndarray,
                        rule: str = "center") -> tuple[float, dict[str, Any]]:
    """The source contact's place along its handle for ``HandleRefiner.place_on`` (``handle_relative``), and
    what was seen of the bar.

    When the detected bar is only a piece of the handle -- an end hidden behind an occluder (``hidden_ends``)
    or the contact off the bar (|rel| > ``OFF_BAR_REL``) -- its length is not the handle's, so a fraction of
    it says nothing about where along the target's (whole) handle to act: with ``rule="center"`` the contact
    goes to the middle of the target's bar (rel 0); ``"relative"`` keeps the fraction (the rule before this
    check). A wholly seen bar keeps its fraction under either rule, bit for bit."""
    check_partial_bar(rule)
    rel = handle_relative(h, c_src)
    hidden = hidden_ends(src_scene, src_mask, h)
    off = abs(rel) > OFF_BAR_REL
    info: dict[str, Any] = {"relative_seen": round(rel, 4), "hidden_ends": hidden, "contact_off_bar": bool(off),
                            "partial": bool(hidden or off), "rule": rule}
    if (hidden or off) and rule == "center":
        return 0.0, info
    return rel, info


def nearest_handle(handles: list[Handle], p: np.ndarray, max_dist: float = np.inf) -> Handle | None:
    best, bd = None, max_dist
    for h in handles:
        d = float(np.min(np.linalg.norm(h.points - p, axis=1)))
        if d < bd:
            best, bd = h, d
    return best


class HandleRefiner:
    """Moves a matched contact onto a detected handle (see module doc).

    With ``select="score"`` every detected handle is scored by the best similarity-map value over its pixels,
    plus optional geometric cues that compare it with the source contact's handle:
    ``w_layout`` x the similarity of the handle's panel to the source's (``parts.layout_similarity``: the
    panel sizes along and across the handle -- a drawer front is not an oven door -- and, with
    ``layout_asym`` > 0, where the handle sits on it: centred like a drawer's or at one edge like a door's;
    off by default, the walks that measure it are the least reliable part), ``w_axis`` x |cos| between the handle axes (world frame: objects stand upright), and
    ``w_world`` x a spatial prior over world positions learnt from the demonstrations: the mean over the
    memory's contacts of the task of exp(-|p - c_e|^2 / 2) in units of the per-axis spread of those contacts
    (floored at ``world_sigma``, which also absorbs the target's own placement noise), i.e. "where the demonstrations acted" (the task places objects so that the
    target handle is in front of the robot; the handle height varies with the object). Without memory
    contacts it falls back to the distance to the source contact."""

    def __init__(self, select: str = "parts", place: str = "relative", max_snap: float = 0.10,
                 w_layout: float = 0.0, w_axis: float = 0.0, w_world: float = 0.0, world_sigma: float = 0.08,
                 layout_asym: float = 0.0, w_feature: float = 1.0, w_describe: float = 1.0,
                 describe_weights: dict[str, float] | None = None, ambiguity_margin: float = 0.05,
                 structure_weights: dict[str, float] | None = None, tie_break: str = "front",
                 w_placement: float = 0.0, placement_sigma: float = 0.08, door_min_doorness: float = 0.0,
                 partial_bar: str = "center"):
        # how a source contact on a partly seen bar is placed (source_bar_relative)
        self.partial_bar = check_partial_bar(partial_bar)
        if select not in ("score", "nearest", "parts", "structure") or place not in ("relative", "project", "center"):
            raise ValueError("select in {structure, parts, score, nearest}; place in {relative, project, center}")
        self.select, self.place, self.max_snap = select, place, max_snap
        self.w_layout, self.w_axis, self.w_world, self.world_sigma = w_layout, w_axis, w_world, world_sigma
        self.layout_asym = layout_asym
        self.w_feature, self.w_describe = w_feature, w_describe
        self.describe_weights = dict(describe_weights or {})
        self.ambiguity_margin = ambiguity_margin
        self.structure_weights = dict(structure_weights or {})
        from afford_studio.affordance.structure import TIE_BREAKS

        if tie_break not in TIE_BREAKS:
            raise ValueError(f"tie_break must be one of {', '.join(TIE_BREAKS)}, got {tie_break!r}")
        self.tie_break = tie_break
        if not (np.isfinite(w_placement) and w_placement >= 0 and np.isfinite(placement_sigma) and placement_sigma > 0):
            raise ValueError(f"need w_placement >= 0 and placement_sigma > 0, got {w_placement!r}, {placement_sigma!r}")
        self.w_placement, self.placement_sigma = float(w_placement), float(placement_sigma)
        if not (np.isfinite(door_min_doorness) and 0.0 <= door_min_doorness <= 1.0):
            raise ValueError(f"need 0 <= door_min_doorness <= 1, got {door_min_doorness!r}")
        self.door_min_doorness = float(door_min_doorness)  # 0: the placement prior is not gated by the task's kind

    def settings(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in ("select", "place", "w_feature", "w_describe", "w_world", "world_sigma",
                                              "w_layout", "w_axis", "describe_weights", "ambiguity_margin",
                                              "structure_weights", "tie_break", "w_placement", "placement_sigma",
                                              "door_min_doorness", "partial_bar")}

    @staticmethod
    def handle_feature(h: Handle, scene: RGBDScene, tgt: DenseView, scores: np.ndarray) -> tuple[float, int]:
        """Best score-map value over the handle's pixels and the index of that handle point."""
        S = tgt.crop.size
        xy = tgt.crop.to_crop(scene.world_to_pixel(h.points))
        x = np.clip(np.round(xy[:, 0]).astype(int), 0, S - 1)
        y = np.clip(np.round(xy[:, 1]).astype(int), 0, S - 1)
        v = scores[y, x]
        k = int(np.argmax(v))
        return float(v[k]), k

    def choose_part(self, handles: list[Handle], scene: RGBDScene, tgt: DenseView, maps: list[np.ndarray],
                    mask: np.ndarray, tgt_points: np.ndarray, src_descs: list, prior_contacts: np.ndarray | None,
                    c_src: np.ndarray | None = None) -> tuple[Handle | None, dict]:
        """The part-level choice: describe every candidate handle's part (``parts.describe_parts``), score it
        against each voting source as ``w_feature`` x its best dense-feature match (that source's map) +
        ``w_describe`` x the similarity of the descriptions, average over the sources (the vote), add
        ``w_world`` x the demonstrations' spatial prior; ``ambiguous`` when the runner-up is within
        ``ambiguity_margin`` of the best."""
        from afford_studio.affordance.parts import describe_parts, description_similarity

        descs = describe_parts(scene, mask, handles, tgt_points)
        per, totals = [], []
        for i, (h, d) in enumerate(zip(handles, descs)):
            feats, sims = [], []
            best_pt = None
            for j, m in enumerate(maps):
                f, k = self.handle_feature(h, scene, tgt, m)
                feats.append(f)
                if j == 0:
                    best_pt = h.points[k]
                sd = src_descs[j] if j < len(src_descs) else None
                if sd is not None:
                    sims.append(description_similarity(d, sd, self.describe_weights)[0])
            feat = float(np.mean(feats))
            desc = float(np.mean(sims)) if sims else 0.0
            total = self.w_feature * feat + self.w_describe * desc
            terms = {"feature": round(feat, 4), "describe": round(desc, 4)}
            if self.w_world > 0 and (prior_contacts is not None or c_src is not None):
                C = prior_contacts if prior_contacts is not None else np.asarray(c_src)[None]
                pw = self.world_prior(h.face_center, C)
                total += self.w_world * pw
                terms["world"] = round(pw, 4)
            terms["total"] = round(total, 4)
            per.append({"index": i, **terms, "description": d.to_dict(), "best_point": best_pt})
            totals.append(total)
        order = np.argsort(-np.asarray(totals))
        best = int(order[0])
        margin = float(totals[best] - totals[order[1]]) if len(order) > 1 else float("inf")
        return handles[best], {"n_handles": len(handles), "handle_scores": per, "chosen": best, "margin": margin,
                               "ambiguous": bool(margin < self.ambiguity_margin), "order": [int(x) for x in order]}

    def choose_structure(self, handles: list[Handle], scene: RGBDScene, tgt: DenseView, scores: np.ndarray,
                         mask: np.ndarray, tgt_points: np.ndarray, src_desc, designation=None,
                         src_front: list | None = None, task_kind: str | None = None) -> tuple[Handle | None, dict]:
        """The structural part choice (``structure`` module): every candidate handle's part is described in
        its object's front and scored against the chosen source's part alone as ``structure_similarity`` +
        ``w_feature`` x its best dense-feature match (the chosen source's map), so neither the memory's other
        entries nor the object's place in the world move the choice.

        - Candidates that cannot be parts (``structure.is_part``: lips, edges) compete only if nothing else does.
        - When the target's front is the source's (``fronts_match``: the same structure, part by part) the
          cues are compared as they are: an exact match gets its own part. Otherwise, when the target's front
          has mirror twins (``has_mirror_twins``), left and right are not told apart (``mirror``) and the
          candidates whose structural score lies within ``ambiguity_margin`` of the best are one role: the
          result is ``ambiguous`` and ``tie_break`` picks among them ("front": nearest the robot's forward
          axis, where the task puts the part to manipulate).
        - ``w_placement`` x ``structure.placement_prior`` of the handle's offset from the robot's forward axis
          is added to every total, except when the fronts match exactly (the structure then decides alone);
          the tie is then taken on the totals, so a part the prior favours is not overruled by a twin pair.
          For a door task (``task_kind`` "door") candidates whose handle sits near the middle of its panel
          (doorness under ``door_min_doorness``) get no prior: a drawer in front of the robot never outweighs
          the door the task asks for.
        - With a ``designation`` (``structure.PartDesignation``) only the candidates that satisfy it compete;
          none satisfying it is a ``StaticTransferError``."""
        from afford_studio.affordance.parts import describe_parts
        from afford_studio.affordance.structure import is_part, rank_candidates

        descs = describe_parts(scene, mask, handles, tgt_points)
        allowed = [i for i, d in enumerate(descs) if is_part(d)] or list(range(len(handles)))
        if designation is not None:
            allowed = [i for i in allowed if designation.matches(descs[i])]
            if not allowed:
                seen = ", ".join(sorted({f"{d.kind} row {d.slot.row_top + 1} col {d.slot.col_left + 1}"
                                         for d in descs if d.slot is not None}))
                raise StaticTransferError(f"no part of the target matches the designation {designation.text!r} "
                                          f"(detected: {seen or 'no part with a slot'})")
        feats = [self.handle_feature(handles[i], scene, tgt, scores) for i in allowed]  # (value, best point)
        rk = rank_candidates([descs[i] for i in allowed], [f for f, _ in feats],
                             [float(handles[i].face_center[1]) for i in allowed], src_desc, src_front,
                             weights=self.structure_weights, w_feature=self.w_feature, w_placement=self.w_placement,
                             placement_sigma=self.placement_sigma, margin=self.ambiguity_margin,
                             tie_break=self.tie_break, front=descs, task_kind=task_kind,
                             door_min_doorness=self.door_min_doorness)
        per = [{"index": i, **terms, "description": descs[i].to_dict(), "best_point": handles[i].points[k]}
               for i, terms, (_, k) in zip(allowed, rk.terms, feats)]
        best, tie, exact, mirror = rk.best, rk.tie, rk.exact, rk.mirror
        order, margin, ambiguous = rk.order, rk.margin, rk.ambiguous
        return handles[allowed[best]], {"n_handles": len(handles), "handle_scores": per, "chosen": best,
                                        "margin": margin, "ambiguous": ambiguous, "order": order,
                                        "exact_front": exact, "mirror": mirror,
                                        "tie": [int(per[j]["index"]) for j in tie],
                                        "source_description": None if src_desc is None else src_desc.to_dict(),
                                        "source_front": [x.to_dict() for x in (src_front or [])],
                                        "designation": None if designation is None else designation.to_dict()}

    def choose(self, handles: list[Handle], c3d_match: np.ndarray, scene: RGBDScene, tgt: DenseView,
               scores: np.ndarray, mask: np.ndarray | None = None, src_part=None,
               c_src: np.ndarray | None = None, prior_contacts: np.ndarray | None = None,
               src_parts: list | None = None) -> tuple[Handle | None, dict]:
        if not handles:
            return None, {"n_handles": 0}
        if self.select == "nearest":
            h = nearest_handle(handles, c3d_match, self.max_snap)
            return h, {"n_handles": len(handles)}
        S = tgt.crop.size
        src_h = getattr(src_part, "handle", None)
        src_layout = None  # layouts of the source part(s): the chosen source and the voting ones
        parts = [p for p in (src_parts or [src_part]) if p is not None and p.extents]
        if self.w_layout > 0 and parts:
            from afford_studio.affordance.parts import layout_descriptor

            src_layout = [layout_descriptor(p.extents) for p in parts]
        best, bs, per = None, -np.inf, []
        grad = None
        if src_layout is not None and mask is not None:
            from afford_studio.affordance.geometry import image_gradient

            grad = image_gradient(scene.color)
        for h in handles:
            xy = tgt.crop.to_crop(scene.world_to_pixel(h.points))
            x = np.clip(np.round(xy[:, 0]).astype(int), 0, S - 1)
            y = np.clip(np.round(xy[:, 1]).astype(int), 0, S - 1)
            feat = float(np.max(scores[y, x]))
            total = feat
            terms = {"feature": round(feat, 4)}
            if src_layout is not None and mask is not None and h.plane is not None:
                from afford_studio.affordance.parts import layout_descriptor, layout_similarity, panel_extents

                ext, _, _ = panel_extents(scene, mask, h, handles, grad=grad)
                dt = layout_descriptor(ext)
                lay = float(np.mean([layout_similarity(dt, d, w_asym=self.layout_asym) for d in src_layout]))
                total += self.w_layout * lay
                terms["layout"] = round(lay, 3)
            if self.w_axis > 0 and src_h is not None:
                ax = abs(float(h.axis @ src_h.axis))
                total += self.w_axis * ax
                terms["axis"] = round(ax, 3)
            if self.w_world > 0 and (c_src is not None or prior_contacts is not None):
                pw = self.world_prior(h.face_center, prior_contacts if prior_contacts is not None else np.asarray(c_src)[None])
                total += self.w_world * pw
                terms["world"] = round(pw, 3)
            terms["total"] = round(total, 4)
            per.append(terms)
            if total > bs:
                best, bs = h, total
        return best, {"n_handles": len(handles), "handle_scores": per}

    def world_prior(self, p: np.ndarray, contacts: np.ndarray) -> float:
        C = np.asarray(contacts, dtype=np.float64).reshape(-1, 3)
        sig = np.maximum(C.std(axis=0), self.world_sigma) if len(C) > 1 else np.full(3, self.world_sigma)
        return float(np.mean(np.exp(-0.5 * np.sum(((np.asarray(p) - C) / sig) ** 2, axis=1))))

    def place_on(self, h: Handle, c3d_match: np.ndarray, rel: float | None) -> np.ndarray:
        if self.place == "center":
            return h.face_center.copy()
        if self.place == "relative" and rel is not None:
            # the handle axis has no sign: take the side nearer the feature match
            cands = [h.face_center + s * rel * h.length * h.axis for s in (1.0, -1.0)]
            return min(cands, key=lambda p: float(np.linalg.norm(p - c3d_match)))
        return h.project_on_face(c3d_match)


class StaticTransfer:
    """Dense-feature contact transfer (see module doc); reuse one instance (models load once)."""

    def __init__(self, featurizer: DenseFeaturizer | None = None, snap_px: float = 50.0, restrict_to_mask: bool = True,
                 refiner: HandleRefiner | None | bool = True, position_prior: float = 0.0):
        self.featurizer = featurizer or DenseFeaturizer()
        self.snap_px = snap_px
        self.restrict_to_mask = restrict_to_mask
        self.refiner = HandleRefiner() if refiner is True else (refiner or None)
        self.position_prior = position_prior

    def view(self, scene: RGBDScene, mask: np.ndarray) -> DenseView:
        return dense_view(self.featurizer, scene.color, mask)

    def transfer(self, src_scene: RGBDScene, src_mask: np.ndarray, c_src: np.ndarray, tgt_scene: RGBDScene,
                 tgt_mask: np.ndarray, src_view: DenseView | None = None, tgt_view: DenseView | None = None,
                 tgt_handles: list[Handle] | None = None, src_handle: Handle | None = None,
                 refine: bool | None = None, tgt_points: np.ndarray | None = None, src_part=None,
                 prior_contacts: np.ndarray | None = None,
                 vote_sources: list[tuple[DenseView, np.ndarray]] | None = None,
                 vote_parts: list | None = None, src_descs: list | None = None, designation=None,
                 src_front: list | None = None, task_kind: str | None = None) -> StaticResult:
        """Transfer ``c_src`` (world, source scene) into the target scene. ``tgt_handles`` (detected on the
        target object; detected here when None) and ``src_handle`` / ``src_part`` (the source contact's handle
        and its ``PartSegmentation``) feed the refinement; ``task_kind`` (the task's part kind) gates the
        structural choice's placement prior."""
        src_view = src_view or self.view(src_scene, src_mask)
        tgt_view = tgt_view or self.view(tgt_scene, tgt_mask)
        src_uv = src_scene.world_to_pixel(np.asarray(c_src, dtype=np.float64))
        sim, scores = score_map(src_view, src_uv, tgt_view, self.position_prior)
        uv, (y, x) = argmax_pixel(scores, tgt_view, self.restrict_to_mask)
        valid = tgt_mask & (tgt_scene.depth > 0)
        hit = nearest_mask_pixel(valid, uv[1], uv[0], self.snap_px)
        if hit is None:  # far off the mask: the nearest valid mask pixel at any distance
            hit = nearest_mask_pixel(valid, uv[1], uv[0], float(np.hypot(*valid.shape)))
        if hit is None:
            raise StaticTransferError("target mask has no pixel with valid depth")
        v, u = hit
        c3d_match = tgt_scene.pixel_to_world(v, u)
        res = StaticResult(c2d_source=np.asarray(src_uv), c2d_match=np.asarray(uv), c2d=np.array([u, v]),
                           c3d_match=np.asarray(c3d_match), c3d=np.asarray(c3d_match), score=float(sim[y, x]))
        do_refine = (self.refiner is not None) if refine is None else (refine and self.refiner is not None)
        if not do_refine:
            return res
        if tgt_handles is None:
            pts = tgt_points if tgt_points is not None else tgt_scene.point_cloud(tgt_mask)
            tgt_handles = detect_handles(pts, tgt_scene.cam_to_world[:3, 3])
        maps = [scores] + [score_map(v, uv_s, tgt_view, self.position_prior)[1] for v, uv_s in (vote_sources or [])]
        if self.restrict_to_mask:
            maps = [np.where(tgt_view.crop_mask, m, -np.inf) for m in maps]
        if src_handle is None and src_part is not None:
            src_handle = src_part.handle
        rel, bar = None, None
        if src_handle is not None:
            rel, bar = source_bar_relative(src_scene, src_mask, src_handle, c_src, self.refiner.partial_bar)
        if self.refiner.select in ("parts", "structure") and tgt_handles:
            pts = tgt_points if tgt_points is not None else tgt_scene.point_cloud(tgt_mask)
            if self.refiner.select == "structure":
                h, info = self.refiner.choose_structure(tgt_handles, tgt_scene, tgt_view, maps[0], tgt_mask, pts,
                                                        (src_descs or [None])[0], designation, src_front,
                                                        task_kind)
            else:
                h, info = self.refiner.choose_part(tgt_handles, tgt_scene, tgt_view, maps, tgt_mask, pts,
                                                   list(src_descs or []), prior_contacts, c_src)
            # refine inside the chosen handle: its best-matching point (the chosen source's map) picks the side
            # of the relative placement
            anchor = info["handle_scores"][info["chosen"]]["best_point"]
            c3d = self.refiner.place_on(h, anchor, rel)
            res.c3d, res.refined, res.handle = c3d, True, h
            res.c2d = np.round(tgt_scene.world_to_pixel(c3d)).astype(int)
            for c in info["handle_scores"]:
                hc = tgt_handles[c["index"]]
                c["contact"] = self.refiner.place_on(hc, c.pop("best_point"), rel)
            res.refine_info = {**info, "snapped": True, "relative": rel, "source_bar": bar,
                               "moved_m": float(np.linalg.norm(c3d - c3d_match))}
            return res
        masked = np.mean(maps, axis=0)  # handle choice on the mean score map of several retrieved sources
        h, info = self.refiner.choose(tgt_handles, res.c3d_match, tgt_scene, tgt_view, masked, mask=tgt_mask,
                                      src_part=src_part, c_src=c_src, prior_contacts=prior_contacts,
                                      src_parts=vote_parts)
        if h is None:
            res.refine_info = {**info, "snapped": False}
            return res
        c3d = self.refiner.place_on(h, res.c3d_match, rel)
        res.c3d, res.refined, res.handle = c3d, True, h
        res.c2d = np.round(tgt_scene.world_to_pixel(c3d)).astype(int)
        res.refine_info = {**info, "snapped": True, "relative": rel, "source_bar": bar,
                           "moved_m": float(np.linalg.norm(c3d - c3d_match))}
        return res
