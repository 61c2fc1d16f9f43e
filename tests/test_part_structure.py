"""The structural part choice's pieces without rendering: slots in a front, the slot distance, the
similarity of descriptions, and part designations (parsing, exact refusals, matching)."""

from __future__ import annotations

import numpy as np
import pytest

from afford_studio.affordance.parts import PartDescription
from afford_studio.affordance.structure import (FrontSlot, PartDesignation, fronts_match, front_slots,
                                                has_mirror_twins, is_part, parse_designation, structure_similarity,
                                                structure_terms)


def _desc(kind="drawer", pos=(0.5, 0.5), size=(0.4, 0.17), hinge="", slot=None, orientation="horizontal",
          height=0.45) -> PartDescription:
    asym = np.array([0.9, 0.0]) if kind == "door" else np.zeros(2)  # a door's handle sits at its panel's edge
    return PartDescription(handle=None, kind=kind, pos=np.array(pos), rank=np.zeros(2), size=np.array(size),
                           hinge=hinge, world=np.zeros(3), asym=asym, slot=slot, orientation=orientation,
                           height=height)


def test_front_slots_rows_and_columns():
    # a dresser of 3 rows; the top row holds twin drawers, the others one each; heights jitter by 2 cm
    u = np.array([-0.15, 0.15, 0.0, 0.01])
    v = np.array([0.62, 0.64, 0.42, 0.20])
    s = front_slots(u, v)
    assert s[0] == FrontSlot(row_top=0, row_bottom=2, n_rows=3, col_left=0, col_right=1, n_cols=2)
    assert s[1] == FrontSlot(row_top=0, row_bottom=2, n_rows=3, col_left=1, col_right=0, n_cols=2)
    assert s[2] == FrontSlot(row_top=1, row_bottom=1, n_rows=3, col_left=0, col_right=0, n_cols=1)
    assert s[3] == FrontSlot(row_top=2, row_bottom=0, n_rows=3, col_left=0, col_right=0, n_cols=1)
    # order of the handles does not matter
    perm = [3, 1, 0, 2]
    assert [front_slots(u[perm], v[perm])[i] for i in range(4)] == [s[j] for j in perm]
    assert front_slots(np.zeros(0), np.zeros(0)) == []


def test_same_part_is_most_similar_and_neighbours_are_not():
    slots = front_slots(np.zeros(4), np.array([0.1, 0.3, 0.5, 0.7]))
    parts = [_desc(pos=(0.5, p), slot=sl, height=h) for sl, p, h in zip(slots, (0.1, 0.37, 0.63, 0.9),
                                                                            (0.1, 0.3, 0.5, 0.7))]
    for i, src in enumerate(parts):
        sims = [structure_similarity(t, src)[0] for t in parts]
        assert sims[i] == pytest.approx(1.0)
        assert int(np.argmax(sims)) == i
        assert all(sims[i] - s > 0.1 for j, s in enumerate(sims) if j != i)
    # another kind costs more than any single other cue
    door = _desc(kind="door", hinge="left", slot=slots[1], pos=(0.5, 0.37), height=0.3)
    assert structure_terms(door, parts[1])["kind"] == 1.0
    assert structure_similarity(door, parts[1])[0] < structure_similarity(parts[0], parts[1])[0]


def test_slot_distance_counts_from_the_end_the_source_is_nearer():
    # source: the top drawer of 3; target: a 4-row front -> its top drawer matches by row, no other does
    src = _desc(slot=FrontSlot(0, 2, 3, 0, 0, 1))
    top4 = _desc(slot=FrontSlot(0, 3, 4, 0, 0, 1))
    second4 = _desc(slot=FrontSlot(1, 2, 4, 0, 0, 1))
    third4 = _desc(slot=FrontSlot(2, 1, 4, 0, 0, 1))  # as far from the bottom as the source: not its role
    bottom4 = _desc(slot=FrontSlot(3, 0, 4, 0, 0, 1))
    assert structure_terms(top4, src)["row"] == 0.0
    assert [structure_terms(t, src)["row"] for t in (second4, third4, bottom4)] == [1.0, 1.0, 1.0]
    # the top drawer of a 2-row source is not "the second from the bottom" of a 4-row target
    top_of_two = _desc(slot=FrontSlot(0, 1, 2, 0, 0, 1))
    assert structure_terms(top4, top_of_two)["row"] == 0.0 and structure_terms(third4, top_of_two)["row"] == 1.0
    # a bottom source counts from the bottom; a source in the middle takes the nearer of both ends
    assert structure_terms(bottom4, _desc(slot=FrontSlot(2, 0, 3, 0, 0, 1)))["row"] == 0.0
    middle = _desc(slot=FrontSlot(1, 1, 3, 0, 0, 1))
    assert structure_terms(second4, middle)["row"] == 0.0 and structure_terms(third4, middle)["row"] == 0.0
    # same counts: index difference, capped at 1
    a, b = _desc(slot=FrontSlot(0, 2, 3, 0, 1, 2)), _desc(slot=FrontSlot(0, 2, 3, 1, 0, 2))
    assert structure_terms(a, b)["col"] == 1.0 and structure_terms(a, a)["col"] == 0.0


def test_hinge_counts_for_doors_only():
    left, right = _desc(kind="door", hinge="left"), _desc(kind="door", hinge="right")
    assert structure_terms(left, right)["hinge"] == 1.0
    assert structure_terms(_desc(), _desc())["hinge"] == 0.0


@pytest.mark.parametrize("text,want", [
    ("top drawer", PartDesignation(kind="drawer", row="top")),
    ("the bottom door", PartDesignation(kind="door", row="bottom")),
    ("left door", PartDesignation(kind="door", col="left")),
    ("row 2", PartDesignation(row=2)),
    ("Row 1 column 2", PartDesignation(row=1, col=2)),
    ("second drawer", PartDesignation(kind="drawer", row=2)),
    ("drawer", PartDesignation(kind="drawer")),
])
def test_parse_designation(text, want):
    got = parse_designation(text)
    assert (got.kind, got.row, got.col) == (want.kind, want.row, want.col)
    assert got.text == text


def test_parse_designation_refuses_with_the_words():
    with pytest.raises(ValueError, match=r"^part designation 'top shelf': unknown word\(s\) shelf; use e.g."):
        parse_designation("top shelf")
    with pytest.raises(ValueError, match=r"^part designation '  ' is empty$"):
        parse_designation("  ")
    with pytest.raises(ValueError, match=r"^part designation 'row 0': row numbers start at 1$"):
        parse_designation("row 0")


def test_designation_matches_slots():
    slots = front_slots(np.array([-0.15, 0.15, 0.0]), np.array([0.6, 0.6, 0.3]))
    twin_l, twin_r, low = (_desc(slot=s) for s in slots)
    top = parse_designation("top drawer")
    assert top.matches(twin_l) and top.matches(twin_r) and not top.matches(low)
    left_top = parse_designation("top left drawer")
    assert left_top.matches(twin_l) and not left_top.matches(twin_r)
    assert parse_designation("row 2").matches(low) and not parse_designation("row 2").matches(twin_l)
    assert not parse_designation("door").matches(low)
    # a door alone in its row named by side: its hinge side
    door = _desc(kind="door", hinge="left", slot=FrontSlot(0, 0, 1, 0, 0, 1))
    assert parse_designation("left door").matches(door) and not parse_designation("right door").matches(door)


def test_mirror_compares_left_and_right_alike():
    slots = front_slots(np.array([-0.15, 0.15]), np.array([0.4, 0.4]))
    left = _desc(kind="door", hinge="left", slot=slots[0], pos=(0.25, 0.5))
    right = _desc(kind="door", hinge="right", slot=slots[1], pos=(0.75, 0.5))
    src = _desc(kind="door", hinge="right", slot=FrontSlot(0, 0, 1, 0, 0, 1), pos=(0.8, 0.5))
    plain = [structure_similarity(t, src)[0] for t in (left, right)]
    mirrored = [structure_similarity(t, src, mirror=True)[0] for t in (left, right)]
    assert plain[1] > plain[0] + 0.1  # as they are: the right-hinged door is the source's
    assert mirrored[0] == pytest.approx(mirrored[1])  # mirrored: one role
    assert has_mirror_twins([left, right])
    assert not has_mirror_twins([left, _desc(kind="door", hinge="left", slot=slots[1], pos=(0.75, 0.5))])
    assert not has_mirror_twins([left])


def test_fronts_match_needs_every_part():
    slots = front_slots(np.zeros(3), np.array([0.1, 0.3, 0.5]))
    front = [_desc(slot=s, pos=(0.5, p)) for s, p in zip(slots, (0.1, 0.5, 0.9))]
    again = [_desc(slot=s, pos=(0.5, p), size=(0.41, 0.172)) for s, p in zip(slots, (0.1, 0.5, 0.9))]
    assert fronts_match(front, again[::-1])
    assert not fronts_match(front, again[:2])
    bigger = [_desc(slot=s, size=(0.6, 0.17)) for s in slots]
    assert not fronts_match(front, bigger)  # another object built alike: sizes tell
    assert not fronts_match(front, [_desc(kind="door", hinge="left", slot=slots[0])] + again[1:])  # a kind differs
    # a double door: slots and sizes decide, a misread hinge ("top" for a side-hinged door seen moved) does not
    two = front_slots(np.array([-0.15, 0.15]), np.array([0.4, 0.4]))
    dd = [_desc(kind="door", hinge="left", slot=two[0]), _desc(kind="door", hinge="right", slot=two[1])]
    misread = [_desc(kind="door", hinge="top", slot=two[0]), _desc(kind="door", hinge="right", slot=two[1])]
    assert fronts_match(dd, dd[::-1]) and fronts_match(dd, misread)
    lip = _desc(size=(0.5, 0.012), slot=FrontSlot(0, 3, 4, 0, 0, 1))
    assert not is_part(lip) and fronts_match(front, again + [lip])  # a countertop lip is no part


def test_pipeline_designation_errors_are_typed():
    from afford_studio.affordance.pipeline import TransferPipeline
    from afford_studio.errors import UsageError

    pipe = TransferPipeline(part_choice="parts")
    with pytest.raises(UsageError, match=r"^part: a part designation needs the structural part choice"):
        pipe._designation("top drawer")
    pipe = TransferPipeline(encoder=pipe.encoder, featurizer=pipe.static.featurizer)
    with pytest.raises(UsageError, match=r"^part: part designation 'top shelf': unknown word"):
        pipe._designation("top shelf")
    assert pipe._designation("top drawer").row == "top" and pipe._designation(None) is None


def _three_column_front():
    """A dresser of one row of three drawers (left, middle, right), the middle one on the robot's axis with
    its bar upright (so it is structurally further from a level-bar source than the outer twins)."""
    u = np.array([-0.3, 0.0, 0.3])
    slots = front_slots(u, np.full(3, 0.4))
    return [_desc(slot=sl, pos=(p, 0.75), height=0.4, orientation=o)
            for sl, p, o in zip(slots, (0.17, 0.5, 0.83), ("horizontal", "vertical", "horizontal"))], list(u)


def test_placement_prior_settles_a_middle_column_the_source_front_lacked():
    from afford_studio.affordance.structure import placement_prior, rank_candidates

    descs, offsets = _three_column_front()
    # source: the left drawer of a two-column row (its left/right twin is the outer pair of the target)
    src = _desc(slot=FrontSlot(0, 1, 2, 0, 1, 2), pos=(0.25, 0.75), height=0.4)
    src_front = [src, _desc(slot=FrontSlot(0, 1, 2, 1, 0, 2), pos=(0.75, 0.75), height=0.4)]
    feats = [0.6, 0.6, 0.6]
    plain = rank_candidates(descs, feats, offsets, src, src_front, w_placement=0.0)
    assert plain.mirror and not plain.exact and plain.best in (0, 2) and plain.ambiguous
    placed = rank_candidates(descs, feats, offsets, src, src_front, w_placement=0.5)
    assert placed.best == 1 and placed.terms[1]["placement"] == pytest.approx(1.0)
    # the outer twins still play one role for the structure: the result stays flagged
    assert placed.tie == [0, 2] and placed.ambiguous
    assert placement_prior(0.08) == pytest.approx(np.exp(-0.5)) and placement_prior(0.3) < 1e-3


def test_an_exact_front_match_ignores_where_the_object_stands():
    from afford_studio.affordance.structure import rank_candidates

    slots = front_slots(np.zeros(3), np.array([0.2, 0.4, 0.6]))
    front = [_desc(slot=s, pos=(0.5, p), height=h) for s, p, h in zip(slots, (0.15, 0.5, 0.85), (0.2, 0.4, 0.6))]
    # the own entry's part is the top drawer; the object moved so that the bottom one faces the robot
    for own in range(3):
        offsets = [0.0 if j == (own + 1) % 3 else 0.14 for j in range(3)]
        rk = rank_candidates(front, [0.5, 0.5, 0.5], offsets, front[own], front, w_placement=0.5)
        assert rk.exact and rk.best == own and "placement" not in rk.terms[own]


def test_twin_doors_moved_sideways_stay_ambiguous_under_the_placement_prior():
    """A double door moved 10 cm sideways: the prior picks the door nearer the robot's axis, and the result is
    still flagged ambiguous (the two doors are one role for the structure)."""
    from afford_studio.affordance.structure import rank_candidates

    slots = front_slots(np.array([-0.15, 0.15]), np.array([0.4, 0.4]))
    left = _desc(kind="door", hinge="left", slot=slots[0], pos=(0.25, 0.5))
    right = _desc(kind="door", hinge="right", slot=slots[1], pos=(0.75, 0.5))
    src = _desc(kind="door", hinge="right", slot=FrontSlot(0, 0, 1, 0, 0, 1), pos=(0.8, 0.5))
    rk = rank_candidates([left, right], [0.5, 0.5], [-0.02, 0.28], src, [src], w_placement=0.5)
    assert rk.mirror and rk.best == 0 and rk.ambiguous and sorted(rk.tie) == [0, 1]


def _door_over_drawer(door_y: float):
    """A cabinet moved sideways: a door above a drawer, the drawer's handle nearer the robot's forward axis."""
    slots = [FrontSlot(0, 1, 2, 0, 0, 1), FrontSlot(1, 0, 2, 0, 0, 1)]
    door = _desc(kind="door", hinge="left", slot=slots[0], pos=(0.85, 0.35), size=(0.4, 0.45), height=0.5)
    drawer = _desc(kind="drawer", slot=slots[1], pos=(0.5, 0.85), size=(0.4, 0.17), height=0.15)
    return [door, drawer], [door_y, 0.0]


def test_door_task_prior_never_favours_a_centred_handle():
    """For a door task the placement prior skips candidates whose handle sits mid-panel (a drawer's): the
    drawer in front of the robot does not outweigh the door, which the structure prefers. Without the gate
    (or with no task kind) the prior does outweigh it; a drawer task is never gated."""
    from afford_studio.affordance.structure import DOOR_PRIOR_MIN_DOORNESS, doorness, rank_candidates

    descs, offsets = _door_over_drawer(0.2)
    src = _desc(kind="door", hinge="left", slot=FrontSlot(0, 0, 1, 0, 0, 1), pos=(0.85, 0.5), size=(0.4, 0.6),
                height=0.45)
    feats = [0.55, 0.7]  # the drawer also matches the dense features a little better
    assert doorness(descs[1]) < DOOR_PRIOR_MIN_DOORNESS <= doorness(descs[0])
    ungated = rank_candidates(descs, feats, offsets, src, [src], w_placement=0.5)
    assert ungated.best == 1  # the failure the gate removes
    gated = rank_candidates(descs, feats, offsets, src, [src], w_placement=0.5, task_kind="door")
    assert gated.best == 0 and gated.terms[1]["placement"] == 0.0
    assert gated.terms[0]["placement"] == pytest.approx(np.exp(-0.5 * (0.2 / 0.08) ** 2), abs=1e-4)
    drawer_task = rank_candidates(descs, feats, offsets, src, [src], w_placement=0.5, task_kind="drawer")
    assert drawer_task.totals == ungated.totals
    off = rank_candidates(descs, feats, offsets, src, [src], w_placement=0.5, task_kind="door", door_min_doorness=0.0)
    assert off.totals == ungated.totals


def test_pipeline_gates_the_prior_by_the_registered_task_kind():
    from afford_studio.affordance.pipeline import TransferPipeline, task_part_kind

    assert TransferPipeline().static.refiner.door_min_doorness == 0.0  # off by default
    assert TransferPipeline(placement_gate=True).static.refiner.door_min_doorness == 0.25

    assert [task_part_kind(t) for t in ("OpenDoor", "PullDrawer", "CloseDrawer")] == ["door", "drawer", "drawer"]
    assert task_part_kind("a user's own task") is None

