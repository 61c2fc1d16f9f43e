"""The named seeds: demo and evaluation noise seeds never collide, the salted streams are independent,
and the collector, the evaluation defaults and the trainer use these very homes."""

from __future__ import annotations

import numpy as np
import pytest

from afford_studio import seeds


def test_eval_and_demo_seeds_of_realistic_ranges_never_collide():
    # 20 collection seeds x 5000 attempts (the project collects 30-300 demos a task) against 100000
    # evaluation episodes (the spatial map runs 1000 positions)
    demo = {seeds.demo_noise_seed(s, a) for s in range(20) for a in range(5000)}
    ev = {seeds.eval_noise_seed(i) for i in range(100_000)}
    assert len(demo) == 20 * 5000 and len(ev) == 100_000
    assert not demo & ev
    assert seeds.families_disjoint(5000, 100_000)


def test_disjointness_bound_is_tight():
    stride, base = seeds.DEMO_SEED_STRIDE, seeds.EVAL_SEED
    assert seeds.families_disjoint(base, stride - base)  # the largest ranges that still never meet
    # one attempt more and collection seed 0 reaches the first evaluation seed
    assert not seeds.families_disjoint(base + 1, 1)
    assert seeds.demo_noise_seed(0, base) == seeds.eval_noise_seed(0)
    # one episode more and the evaluation reaches collection seed 1's first attempt
    assert not seeds.families_disjoint(1, stride - base + 1)
    assert seeds.eval_noise_seed(stride - base) == seeds.demo_noise_seed(1, 0)


def test_demo_seed_rejects_negative_inputs():
    with pytest.raises(ValueError, match="attempt >= 0"):
        seeds.demo_noise_seed(0, -1)


def test_salted_streams_differ_for_every_seed():
    for s in (0, 1, seeds.INITIAL_STATE_SALT, seeds.OBSERVATION_SALT, seeds.EVAL_SEED):
        a = np.random.default_rng([s, seeds.INITIAL_STATE_SALT]).random(4)
        b = np.random.default_rng([s, seeds.OBSERVATION_SALT]).random(4)
        assert not np.allclose(a, b)


def test_the_collector_and_eval_use_these_seeds():
    import inspect

    from afford_studio.data.collect import CollectSpec, attempt_plan
    from afford_studio.eval.commands import EVAL_SEED, eval_cmd, spatial_map
    from afford_studio.eval.suite import eval_suite

    spec = CollectSpec(task="PullDrawer", split="seen_instance", level="easy", seed=3, n_points=64, width=64, height=48)
    assert attempt_plan(spec, ["a", "b", "c"], 7) == ("b", seeds.demo_noise_seed(3, 7))
    assert EVAL_SEED == seeds.EVAL_SEED
    assert inspect.signature(spatial_map).parameters["seed"].default == seeds.EVAL_SEED
    from afford_studio.eval.commands import eval_seed

    for fn in (eval_cmd, eval_suite):  # no seed given: the default base, or the seed set's
        assert inspect.signature(fn).parameters["seed"].default is None
    assert eval_seed(None, None) == seeds.EVAL_SEED and eval_seed(7, "dev") == 7
    assert eval_seed(None, "dev") == seeds.EVAL_SET_SEEDS["dev"] and eval_seed(None, "test") == seeds.EVAL_SET_SEEDS["test"]


def test_closed_loop_seed_sets_are_disjoint_from_demos_and_each_other():
    from afford_studio.eval.runner import make_specs

    n = 100_000
    for base in seeds.EVAL_SET_SEEDS.values():
        assert seeds.families_disjoint(10_000, n, base=base)
    lo = sorted(seeds.EVAL_SET_SEEDS.values())
    assert lo[0] + n <= lo[1] and seeds.EVAL_SEED + n <= lo[0]
    dev = make_specs("PullDrawer", "unseen_category", "easy", 30, seed=seeds.EVAL_SET_SEEDS["dev"], seed_set="dev")
    test = make_specs("PullDrawer", "unseen_category", "easy", 30, seed=seeds.EVAL_SET_SEEDS["test"], seed_set="test")
    objs = lambda specs: {(s.category, s.instance) for s in specs}  # noqa: E731
    assert len(objs(dev)) == seeds.EVAL_SET_OBJECTS and len(objs(test)) == seeds.EVAL_SET_OBJECTS
    assert not objs(dev) & objs(test)  # new instances, never the same object
    table = make_specs("PullDrawer", "unseen_category", "easy", 30)
    assert not objs(table) & (objs(dev) | objs(test))
    seen = make_specs("PullDrawer", "seen_instance", "easy", 10, seed=seeds.EVAL_SET_SEEDS["dev"], seed_set="dev")
    assert objs(seen) == objs(make_specs("PullDrawer", "seen_instance", "easy", 10))  # the training objects


def test_train_step_seed_is_unchanged():
    # these values are part of bit-identical resumption: a run resumed by a newer version must draw the same
    assert seeds.train_step_seed(0, 0) == 12_345
    assert seeds.train_step_seed(2, 5) == 2 * 1_000_003 + 5 * 7_919 + 12_345
