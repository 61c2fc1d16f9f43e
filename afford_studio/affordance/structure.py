"""A part's place in its object's structure, and the structural part choice built on it.

The transfer has to pick one of the target object's movable parts (its detected handles) as the one that
plays the role of the source entry's part. Appearance (dense features) and the demonstrations' positions in
the robot's frame both change with what else is in the memory and where the object stands; the object's own
structure does not. A part is placed in its front by:

- its **slot** (``FrontSlot``): the row of handles it sits in, counted from the top and from the bottom, and
  its column inside that row, counted from the left and from the right (as seen from the camera), with the
  row and column counts. Rows are handle heights closer than ``ROW_TOL``; columns, horizontal positions closer
  than ``COL_TOL`` within one row;
- its kind (door / drawer), hinge side (doors), handle orientation (along the front's horizontal or
  vertical), panel size, normalised position in the object's front box, the handle's height above the
  floor (the world's z: unchanged by where the object stands on the floor or how it is turned about the
  vertical), and its *reach rank*: where it comes among the object's parts of its kind by how near its handle
  is to the height the arm reaches best (``reach_ranked``; a demonstration of "the drawer at arm height" carries
  over as that, whatever the number of rows).

``structure_similarity`` compares a target candidate with the source part cue by cue; every cue is 0 for
the same part of the same instance, so an exact match always wins over the instance's other parts, whatever
else the memory holds and at any pose (the pipeline scores against the chosen source alone).

A task or a user can also *designate* the part (``PartDesignation``: "top drawer", "left door", "row 2",
"column 1 of row 1", a kind alone); the choice is then made among the candidates that satisfy it.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from afford_studio.affordance.parts import PartDescription

ROW_TOL = 0.06  # m: handles at heights closer than this share a row
COL_TOL = 0.08  # m: handles of one row at horizontal positions closer than this share a column
HEIGHT_SCALE = 0.15  # m: a height difference of this much (or more) counts as a full mismatch

# Weights of the cues in ``structure_similarity``, chosen on the dev seeds only: the transfer benchmark's dev
# set (both tasks, 180 scenes) and the robustness benchmark's PullDrawer dev run (360 transfers), candidates
# re-scored offline from the logged descriptions. Reach 2 / height 0.5 took the dev wrong parts from 18 to 2
# of 540 (the reach rank settles "which drawer of a 4-row dresser plays the role of the top one of 2");
# row / position 0.5 or 1 made no difference there.
STRUCTURE_WEIGHTS: dict[str, float] = {"kind": 3.0, "hinge": 1.5, "orientation": 1.0, "row": 1.0, "col": 1.0,
                                       "pos": 1.0, "size": 1.0, "height": 0.5, "reach": 2.0}
# How a tie between structurally equal candidates (mirror twins: the two doors of a double door, twin drawers
# of one row) is broken: "front" = the one nearest the robot's forward axis (the world's x axis through the
# robot base, |y| smallest), which is where our tasks, like the paper's, place the part to manipulate;
# "score" = the higher total score (dense features)
TIE_BREAKS = ("front", "score")
# The task's placement as a prior: our tasks (like the paper's) put the part to manipulate in front of the robot,
# so a candidate whose handle lies y metres off the robot's forward axis gains PLACEMENT_WEIGHT x
# exp(-y^2 / 2 PLACEMENT_SIGMA^2). It matters only between parts the structure cannot tell apart (a middle
# column the source's front did not have, the twins of a double door); an exact front match (the same
# structure, part by part: the same instance) does without it, so an own entry gives its own part at any pose.
# Chosen on the dev seeds (main, robustness and family benchmarks, candidates re-scored offline).
PLACEMENT_WEIGHT = 0.5
PLACEMENT_SIGMA = 0.08  # m


# For a door task the prior skips candidates whose handle sits near the middle of its panel (doorness under
# this): such a handle cannot open a hinged door, so a drawer in front of the robot never outweighs the door
# the task asks for. Drawer tasks are not gated: a drawer's handle may sit off-centre and read as a door's.
# The part kind comes from the task, not from the source's picture (a door whose handle sits a third of the way
# in reads as a drawer). Chosen on the dev seeds (candidates re-scored offline).
DOOR_PRIOR_MIN_DOORNESS = 0.25
# Off by default: neutral on dev, and on test it removed two wrong parts (a drawer in front of the robot taken
# over a door) and made two (a door whose handle reads mid-panel lost its prior): a target's doorness is no
# more reliable than the source's. ``TransferPipeline(placement_gate=True)`` turns it on.
PLACEMENT_GATE_DEFAULT = False


def placement_prior(y: float, sigma: float = PLACEMENT_SIGMA) -> float:
    """exp(-y^2 / 2 sigma^2): 1 on the robot's forward axis (world y = 0), about 0.6 at one sigma off it."""
    return float(np.exp(-0.5 * (float(y) / sigma) ** 2))


@dataclass(frozen=True)
class FrontSlot:
    """Where a handle sits among the object's handles (0-based indices)."""

    row_top: int  # row counted from the top
    row_bottom: int  # row counted from the bottom
    n_rows: int
    col_left: int  # column inside its row, counted from the left (as seen from the camera)
    col_right: int
    n_cols: int  # columns in its row

    def to_dict(self) -> dict:
        return {"row_top": self.row_top, "row_bottom": self.row_bottom, "n_rows": self.n_rows,
                "col_left": self.col_left, "col_right": self.col_right, "n_cols": self.n_cols}


def _levels(x: np.ndarray, tol: float) -> tuple[np.ndarray, int]:
    """Level index of each value (values closer than ``tol`` to their sorted neighbour share a level) and the
    number of levels."""
    x = np.asarray(x, dtype=np.float64)
    if len(x) == 0:
        return np.zeros(0, dtype=int), 0
    order = np.argsort(x, kind="stable")
    lv = np.zeros(len(x), dtype=int)
    k = 0
    for a, b in zip(order[:-1], order[1:]):
        if x[b] - x[a] > tol:
            k += 1
        lv[b] = k
    return lv, k + 1


def front_slots(u: np.ndarray, v: np.ndarray, row_tol: float = ROW_TOL, col_tol: float = COL_TOL) -> list[FrontSlot]:
    """Slots of handles at front coordinates ``u`` (N,) (horizontal, left -> right) and ``v`` (N,) (height)."""
    u, v = np.asarray(u, dtype=np.float64), np.asarray(v, dtype=np.float64)
    row, n_rows = _levels(v, row_tol)  # 0 = lowest
    out: list[FrontSlot | None] = [None] * len(u)
    for r in range(n_rows):
        idx = np.nonzero(row == r)[0]
        col, n_cols = _levels(u[idx], col_tol)
        for i, c in zip(idx, col):
            out[int(i)] = FrontSlot(row_top=n_rows - 1 - r, row_bottom=r, n_rows=n_rows,
                                    col_left=int(c), col_right=n_cols - 1 - int(c), n_cols=n_cols)
    return out  # type: ignore[return-value]


def _slot_distance(a_first: int, a_last: int, b_first: int, b_last: int, n_a: int, n_b: int) -> float:
    """0 for the same slot of target ``a`` and source ``b`` (indices counted from the first and from the last
    end, and the counts); with equal counts the index difference (capped at 1). With different counts the
    slot is counted from the end the source's part is nearer (a top drawer stays the top drawer, not "the
    second from the bottom" of a taller front); a source exactly in the middle takes the nearer of both."""
    if n_a == n_b:
        return float(min(abs(a_first - b_first), 1))
    if b_first < b_last:
        return float(min(abs(a_first - b_first), 1))
    if b_last < b_first:
        return float(min(abs(a_last - b_last), 1))
    return float(min(abs(a_first - b_first), abs(a_last - b_last), 1))


MIRROR_HINGE = {"left": "right", "right": "left", "top": "top", "bottom": "bottom"}  # hinge side seen in a mirror


def hinge_of(d: "PartDescription") -> str:
    """The door's hinge side for the structural comparison (``hinge_side`` where described, else ``hinge``)."""
    return getattr(d, "hinge_side", "") or d.hinge


def doorness(d: "PartDescription") -> float:
    """0 (a drawer: handle centred on its panel) .. 1 (a door: handle at an edge), from the handle's offset
    on its panel; a continuous version of ``kind`` (off-centre drawer handles read half-way)."""
    a = float(np.max(np.asarray(d.asym))) if d.asym is not None and len(d.asym) else (1.0 if d.kind == "door" else 0.0)
    return float(np.clip((a - DOOR_ASYM_LO) / (DOOR_ASYM_HI - DOOR_ASYM_LO), 0.0, 1.0))


DOOR_ASYM_LO, DOOR_ASYM_HI = 0.25, 0.65  # handle offset / half panel size: below = drawer-like, above = door-like


def structure_terms(t: "PartDescription", s: "PartDescription", mirror: bool = False) -> dict[str, float]:
    """Per-cue distances (each 0..1, 0 = the same) of target candidate ``t`` to source part ``s``.

    ``mirror``: left and right are not told apart (the column counted from either side, the horizontal
    position or its mirror image, a left hinge = a right hinge): for a target whose front has mirror twins."""
    kd = abs(doorness(t) - doorness(s))
    if t.kind == "door" and s.kind == "door":
        th, sh = hinge_of(t), hinge_of(s)
        same = th == sh or (mirror and MIRROR_HINGE.get(th) == sh)
        hinge = 0.0 if same else 1.0
    else:
        hinge = 0.0
    dx = abs(float(t.pos[0]) - float(s.pos[0]))
    if mirror:
        dx = min(dx, abs(1.0 - float(t.pos[0]) - float(s.pos[0])))
    d = {
        "kind": float(kd),
        "hinge": hinge,
        "orientation": float(bool(t.orientation and s.orientation and t.orientation != s.orientation)),
        "pos": 0.5 * (dx + abs(float(t.pos[1]) - float(s.pos[1]))),
        "size": float(np.mean(np.minimum(np.abs(np.log(np.maximum(t.size, 1e-3) / np.maximum(s.size, 1e-3))), 1.0))),
        "height": float(min(abs(t.height - s.height) / HEIGHT_SCALE, 1.0)),
        "reach": float(min(abs(int(getattr(t, "reach_rank", 0)) - int(getattr(s, "reach_rank", 0))), 1)),
    }
    if t.slot is not None and s.slot is not None:
        a, b = t.slot, s.slot
        d["row"] = _slot_distance(a.row_top, a.row_bottom, b.row_top, b.row_bottom, a.n_rows, b.n_rows)
        col = _slot_distance(a.col_left, a.col_right, b.col_left, b.col_right, a.n_cols, b.n_cols)
        if mirror:
            col = min(col, _slot_distance(a.col_right, a.col_left, b.col_left, b.col_right, a.n_cols, b.n_cols))
        d["col"] = col
    else:
        d["row"] = d["col"] = 0.0
    return d


def structure_similarity(t: "PartDescription", s: "PartDescription", weights: dict[str, float] | None = None,
                         mirror: bool = False) -> tuple[float, dict[str, float]]:
    """1 minus the weighted mean of ``structure_terms`` (1 = the same place in the same structure)."""
    w = {**STRUCTURE_WEIGHTS, **(weights or {})}
    d = structure_terms(t, s, mirror)
    tot = sum(w.get(k, 0.0) for k in d)
    return 1.0 - sum(w.get(k, 0.0) * d[k] for k in d) / max(tot, 1e-9), d


REACH_TOL = 0.03  # m: handle heights whose distances to the reach height differ less than this share a reach rank


def reach_ranked(descs: list["PartDescription"]) -> list["PartDescription"]:
    """Set each part's ``reach_rank``: its rank among the object's parts of its kind by how far its handle is
    from the height the arm reaches most comfortably (``assets.annotation.REACH_HEIGHT``), 0 = nearest; the
    height above the floor does not change with where the object stands or how it is turned. Lips and edges
    (not ``is_part``) get the rank after the last. Returns ``descs``."""
    from afford_studio.assets.annotation import REACH_HEIGHT

    for kind in {d.kind for d in descs}:
        idx = sorted((i for i, d in enumerate(descs) if d.kind == kind and is_part(d)),
                     key=lambda i: abs(descs[i].height - REACH_HEIGHT))
        r, prev = -1, None
        for i in idx:
            v = abs(descs[i].height - REACH_HEIGHT)
            if prev is None or v - prev > REACH_TOL:
                r += 1
            prev = v
            descs[i].reach_rank = r
        for i, d in enumerate(descs):
            if d.kind == kind and not is_part(d):
                d.reach_rank = r + 1
    return descs


MIN_PANEL = 0.04  # m: a "part" whose panel is thinner than this either way is an edge or lip, not a door or drawer
# Relative panel-size difference (log ratio) within which two parts count as the same part (the front match)
# and two mirror twins as equal. Sizes move with the viewpoint: on dev an object matched to its own entry
# measures up to 0.2 off (a panel seen from the side), while other instances of a category start at 0.11, so
# no tolerance separates the two. Matching by slots alone (tried) made other instances' double doors "the same
# object" and compared their left and right as they are, against the task's part in front of the robot (4/30
# wrong on the main test bench); 0.12 is kept.
SAME_FRONT_SIZE_TOL = 0.12


def is_part(d: "PartDescription") -> bool:
    """Whether a candidate can be a movable part: its panel is at least ``MIN_PANEL`` both ways (countertop
    lips and plinth edges detected as bars are not)."""
    return bool(np.min(d.size) >= MIN_PANEL)


def _same_part(a: "PartDescription", b: "PartDescription", tol: float = SAME_FRONT_SIZE_TOL) -> bool:
    """The same part in two fronts: the same kind in the same slot, with panel sizes within ``tol`` (log
    ratio). The size check is what tells "the same object at another pose" from "another object built
    alike"; it is imperfect both ways (see ``SAME_FRONT_SIZE_TOL``)."""
    if a.slot is None or b.slot is None or a.kind != b.kind:
        return False
    if (a.slot.row_top, a.slot.col_left, a.slot.n_rows, a.slot.n_cols) != (b.slot.row_top, b.slot.col_left,
                                                                           b.slot.n_rows, b.slot.n_cols):
        return False
    return bool(np.all(np.abs(np.log(np.maximum(a.size, 1e-3) / np.maximum(b.size, 1e-3))) < tol))


def fronts_match(src: list["PartDescription"], tgt: list["PartDescription"]) -> bool:
    """Whether two fronts have the same structure: the same number of parts and, for each, a part of the same
    kind in the same slot with a similar panel size (``_same_part``): the same object at another pose (or a copy
    of it). The structural choice then compares left and right as they are and skips the placement prior."""
    src, tgt = [d for d in src if is_part(d)], [d for d in tgt if is_part(d)]
    if not src or len(src) != len(tgt):
        return False
    left = list(tgt)
    for a in src:
        k = next((i for i, b in enumerate(left) if _same_part(a, b)), None)
        if k is None:
            return False
        left.pop(k)
    return True


def has_mirror_twins(descs: list["PartDescription"]) -> bool:
    """Whether the front has two parts that are each other's mirror image (same row, mirrored columns, the
    same size, mirrored hinges for doors): then "which of the two" is not a question of structure."""
    ps = [d for d in descs if is_part(d) and d.slot is not None]
    for i, a in enumerate(ps):
        for b in ps[i + 1:]:
            if a.slot.row_top != b.slot.row_top or a.slot.n_cols != b.slot.n_cols or a.slot.n_cols < 2:
                continue
            if a.slot.col_left != b.slot.col_right or a.kind != b.kind:
                continue
            if a.kind == "door" and MIRROR_HINGE.get(hinge_of(a)) != hinge_of(b):
                continue
            if np.all(np.abs(np.log(np.maximum(a.size, 1e-3) / np.maximum(b.size, 1e-3))) < 2 * SAME_FRONT_SIZE_TOL):
                return True
    return False


# ----------------------------------------------------------------------------- designation
_ORDINALS = {"first": 1, "second": 2, "third": 3, "fourth": 4, "fifth": 5}


@dataclass(frozen=True)
class PartDesignation:
    """A part named by its structure: kind, row (1-based from the top, or "top" / "bottom" / "middle"),
    column in its row (1-based from the left, or "left" / "right"), hinge side. Unset fields match any part."""

    kind: str | None = None  # "door" | "drawer"
    row: int | str | None = None  # 1-based from the top, or "top" | "bottom" | "middle"
    col: int | str | None = None  # 1-based from the left, or "left" | "right"
    text: str = ""

    def matches(self, d: "PartDescription") -> bool:
        if self.kind is not None and d.kind != self.kind:
            return False
        s = d.slot
        if s is None:
            return self.row is None and self.col is None
        if self.row is not None and not _row_ok(self.row, s):
            return False
        if self.col is not None and not _col_ok(self.col, s, d):
            return False
        return True

    def to_dict(self) -> dict:
        return {"text": self.text, "kind": self.kind, "row": self.row, "col": self.col}


def _row_ok(row: int | str, s: FrontSlot) -> bool:
    if row == "top":
        return s.row_top == 0
    if row == "bottom":
        return s.row_bottom == 0
    if row == "middle":
        return s.n_rows >= 3 and s.row_top > 0 and s.row_bottom > 0
    return s.row_top == int(row) - 1


def _col_ok(col: int | str, s: FrontSlot, d: "PartDescription") -> bool:
    if col in ("left", "right"):
        if s.n_cols > 1:
            return (s.col_left if col == "left" else s.col_right) == 0
        # alone in its row: a door named by side means its handle side ("left door" = the door on the left,
        # hinged on the left, as a person standing in front names it)
        return d.kind == "door" and hinge_of(d) == col
    return s.col_left == int(col) - 1


def parse_designation(text: str) -> PartDesignation:
    """Parse "top drawer", "left door", "bottom", "row 2", "row 1 column 2", "second drawer", "door".

    Raises ValueError naming the words it does not understand."""
    raw = str(text).strip()
    words = re.findall(r"[a-z]+|\d+", raw.lower())
    if not words:
        raise ValueError(f"part designation {text!r} is empty")
    kind = row = col = None
    i = 0
    unknown = []
    while i < len(words):
        w = words[i]
        nxt = words[i + 1] if i + 1 < len(words) else None
        if w in ("drawer", "drawers"):
            kind = "drawer"
        elif w in ("door", "doors"):
            kind = "door"
        elif w in ("top", "upper"):
            row = "top"
        elif w in ("bottom", "lower"):
            row = "bottom"
        elif w == "middle":
            row = "middle"
        elif w in ("left", "right"):
            col = w
        elif w == "row" and nxt is not None and nxt.isdigit():
            row, i = int(nxt), i + 1
        elif w in ("column", "col") and nxt is not None and nxt.isdigit():
            col, i = int(nxt), i + 1
        elif w in _ORDINALS:
            row = _ORDINALS[w]
        elif w in ("the", "of", "in", "one"):
            pass
        else:
            unknown.append(w)
        i += 1
    if unknown:
        raise ValueError(f"part designation {text!r}: unknown word(s) {', '.join(unknown)}; use e.g. 'top drawer', "
                         "'left door', 'row 2', 'row 1 column 2'")
    for name, val in (("row", row), ("column", col)):
        if isinstance(val, int) and val < 1:
            raise ValueError(f"part designation {text!r}: {name} numbers start at 1")
    return PartDesignation(kind=kind, row=row, col=col, text=raw)


@dataclass
class StructureRanking:
    """The structural choice among candidate parts (indices into the candidates ``rank_candidates`` got)."""

    best: int  # the chosen candidate
    order: list[int]  # candidates by total, best first (the chosen one first after a tie-break)
    totals: list[float]  # structure similarity + w_feature x feature (+ w_placement x placement prior)
    terms: list[dict[str, Any]]  # per candidate: feature, structure, distances, placement, total (rounded, for logs)
    exact: bool  # the target's front matches the source's part for part
    mirror: bool  # left and right compared alike (mirror twins in a front that is not the source's)
    tie: list[int]  # candidates within the margin of the best structural score in a mirror front (one role)
    margin: float  # total of the chosen one minus that of the best candidate in another slot
    ambiguous: bool  # margin under the ambiguity margin, or a tie between slots


def rank_candidates(descs: list, features: list[float], offsets: list[float], src_desc, src_front: list | None,
                    weights: dict[str, float] | None = None, w_feature: float = 0.25, w_placement: float = 0.0,
                    placement_sigma: float = PLACEMENT_SIGMA, margin: float = 0.05,
                    tie_break: str = "front", front: list | None = None,
                    task_kind: str | None = None,
                    door_min_doorness: float = DOOR_PRIOR_MIN_DOORNESS) -> StructureRanking:
    """Rank candidate parts (their ``PartDescription``s, best dense-feature values and handle offsets y from
    the robot's forward axis, metres) against the source's part ``src_desc`` (None: features only) in the
    source's front ``src_front``; ``front``: every part of the target's front, for the exact-match test (default
    ``descs``: a designation narrows the candidates, not the front); ``task_kind``: the part kind of the task
    ("door" | "drawer" | None), which gates the placement prior (``DOOR_PRIOR_MIN_DOORNESS``). The rules are ``static.HandleRefiner.choose_structure``'s; kept free of
    images so they can be read and tested on descriptions alone."""
    exact = bool(src_front) and fronts_match(src_front, descs if front is None else front)
    mirror = (not exact) and has_mirror_twins(descs)
    totals, structs, terms = [], [], []
    for d, f, y in zip(descs, features, offsets):
        t: dict[str, Any] = {"feature": round(float(f), 4)}
        total, sim = w_feature * float(f), 0.0
        if src_desc is not None:
            sim, dist = structure_similarity(d, src_desc, weights, mirror=mirror)
            total += sim
            t["structure"] = round(sim, 4)
            t["distances"] = {key: round(v, 3) for key, v in dist.items()}
        if w_placement > 0 and not exact:
            gated = task_kind == "door" and doorness(d) < door_min_doorness
            prior = 0.0 if gated else placement_prior(y, placement_sigma)
            total += w_placement * prior
            t["placement"] = round(prior, 4)
        t["total"] = round(total, 4)
        totals.append(total)
        structs.append(sim)
        terms.append(t)
    order = [int(j) for j in np.argsort(-np.asarray(totals), kind="stable")]
    best = order[0]
    tie: list[int] = []  # the structure's tie (one role): what makes the result ambiguous
    if mirror and src_desc is not None:
        tie = [j for j in range(len(descs)) if structs[j] >= max(structs) - margin]
        # the choice among twins: with the prior, among the totals (a part the prior favours is not overruled
        # by a twin pair); the flag stays the structure's, since the prior is a guess about the scene
        pick = [j for j in range(len(descs)) if totals[j] >= max(totals) - margin] if w_placement > 0 else tie
        if len({descs[j].slot for j in pick}) > 1 and tie_break == "front":
            best = min(pick, key=lambda j: abs(offsets[j]))
            order = [best] + [j for j in order if j != best]
    # rivals: candidates in another slot (pieces of one handle bar -- a bar on two standoffs can be detected as
    # two clusters -- share a slot and never make the choice ambiguous)
    slot = descs[best].slot
    rivals = [j for j in order[1:] if slot is None or descs[j].slot != slot]
    gap = float(totals[best] - totals[rivals[0]]) if rivals else float("inf")
    ambiguous = bool(gap < margin) or len({descs[j].slot for j in tie}) > 1
    return StructureRanking(best, order, totals, terms, exact, mirror, tie, gap, ambiguous)
