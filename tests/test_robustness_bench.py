"""The robustness and family benchmarks' plans without rendering: which scenes, which memories, which seeds,
and the summary's counts and intervals."""

from __future__ import annotations

import numpy as np
import pytest

from afford_studio.affordance.robustness import (MEMORIES, PLACEMENTS, memory_ids, memory_plan, scene_jobs,
                                                 summarize)
from afford_studio.seeds import ROBUST_SET_SEEDS

TRAIN = [("m-a-0", "cab", 0, "p", 1), ("m-a-1", "cab", 0, "p", 2), ("m-b-0", "cab", 1, "p", 3),
         ("m-c-0", "mw", 0, "p", 4)]
OTHERS = [("o-x", "fridge", 7, "p", 9)]


def test_memory_compositions():
    rng = np.random.default_rng(0)
    assert memory_ids("full", "cab-0", TRAIN, OTHERS, rng) == ["m-a-0", "m-a-1", "m-b-0", "m-c-0"]
    assert memory_ids("one_per_object", "cab-0", TRAIN, OTHERS, rng) == ["m-a-0", "m-b-0", "m-c-0"]
    assert memory_ids("own_only", "cab-0", TRAIN, OTHERS, rng) == ["m-a-0"]
    own_plus = memory_ids("own_plus_one", "cab-0", TRAIN, OTHERS, rng)
    assert own_plus[0] == "m-a-0" and len(own_plus) == 2 and own_plus[1] in ("m-b-0", "m-c-0")
    assert memory_ids("with_others", "cab-0", TRAIN, OTHERS, rng)[-1] == "o-x"
    assert memory_ids("without_own", "cab-0", TRAIN, OTHERS, rng) == ["m-b-0", "m-c-0"]
    # an object without entries (a new instance) has no own_* memories
    assert memory_ids("own_only", "cab-5", TRAIN, OTHERS, rng) is None
    with pytest.raises(ValueError, match="unknown memory 'half'"):
        memory_ids("half", "cab-0", TRAIN, OTHERS, rng)


def test_scene_jobs_seeds_are_distinct_and_in_the_set_range():
    jobs = scene_jobs("PullDrawer", "dev", PLACEMENTS, poses=3)
    assert len(jobs) == 5 * len(PLACEMENTS) * 3  # the 5 training objects
    seeds = [j[-1] for j in jobs]
    assert len(set(seeds)) == len(seeds)
    assert min(seeds) >= ROBUST_SET_SEEDS["dev"] and max(seeds) < ROBUST_SET_SEEDS["test"]
    test = {j[-1] for j in scene_jobs("PullDrawer", "test", PLACEMENTS, poses=3)}
    assert not test & set(seeds)
    with pytest.raises(ValueError, match="unknown placement 'moon'"):
        scene_jobs("PullDrawer", "dev", ["moon"])
    with pytest.raises(ValueError, match="unknown seed set 'val'"):
        scene_jobs("PullDrawer", "val")


def test_memory_plan_uses_training_objects_and_one_entry_per_unseen_category():
    train, others = memory_plan("OpenDoor")
    assert len(train) == 10 and len({t[0] for t in train}) == 10
    cats = [o[1] for o in others]
    assert len(cats) == len(set(cats)) and not set(cats) & {t[1] for t in train}


def test_summary_counts_and_intervals():
    rows = []
    for mem in MEMORIES:
        for pl in PLACEMENTS:
            rows.append({"pipeline": "default", "memory": mem, "placement": pl, "split": "seen_instance",
                         "wrong_part": mem == "without_own" and pl == "workspace", "ambiguous": False})
    s = summarize(rows)["default"]
    assert s["all"]["n"] == len(MEMORIES) * len(PLACEMENTS) and s["all"]["wrong_part"] == 1
    assert s["same_instance_memories"]["wrong_part"] == 0  # without_own holds no entry of the object
    assert s["per_memory"]["without_own"]["wrong_part"] == 1 and s["per_placement"]["workspace"]["n"] == len(MEMORIES)
    lo, hi = s["all"]["wrong_part_wilson95"]
    assert 0.0 < lo < 1 / 24 < hi < 0.3
