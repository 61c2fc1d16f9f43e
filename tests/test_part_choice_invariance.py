"""The structural part choice on rendered scenes: a target matched to its own memory entry gets that entry's
part at every pose (hard noise, and moved across the workspace) and whatever else the memory holds; a
designated part ("top drawer", "row 3") is honoured, and one the object does not have is refused by name."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from afford_studio.affordance.bench import part_truths, wrong_part

pytestmark = [pytest.mark.render, pytest.mark.slow]

# (task, category, seed): a 4-row dresser, a base cabinet with twin drawers over a door, a double-door wall
# cabinet (training objects; their entries are the exact-match case)
OBJECTS = [("PullDrawer", "drawer_cabinet", 2), ("PullDrawer", "base_cabinet", 0), ("OpenDoor", "wall_cabinet", 0)]
OTHERS = {"PullDrawer": [("drawer_cabinet", 0), ("drawer_cabinet", 1), ("base_cabinet", 1)],
          "OpenDoor": [("cabinet", 0), ("cabinet", 1), ("microwave", 0)]}
MEMORY_POSE, OTHER_POSE = 100_020, 100_030  # memory seeds of the bench's range; the scenes use others


def _render(task, cat, seed, noise_seed, level="easy", move=None):
    from afford_studio.assets.catalog import get_asset
    from afford_studio.assets.splits import find_entry
    from afford_studio.sim.tasks import TaskEnv

    env = TaskEnv(task, find_entry(task, cat, seed), level=level)
    try:
        env.reset(seed=noise_seed)
        if move is not None:
            xy = np.asarray(env.object_pose)[:2, 3] + np.asarray(move[:2])
            env.set_object_xy(xy, yaw_delta=move[2])
        sc = env.capture()
        return sc, env.gt_contact(), env.gt_trajectory(), env.entry.part, part_truths(get_asset(cat, seed), env.object_pose)
    finally:
        env.close()


def _add(mem, task, cat, seed, ns):
    sc, c, tau, part, _ = _render(task, cat, seed, ns)
    mem.add(task, c, tau, sc, category=cat, object_id=f"{cat}-{seed}", part=part, entry_id=f"{cat}-{seed}-{ns}")


@pytest.fixture(scope="module")
def pipe(render_ok):
    from afford_studio.affordance.pipeline import TransferPipeline
    from afford_studio.sim.scene import SimScene

    keep = SimScene()  # keeps the renderer warm for the module's scenes
    keep.capture()
    yield TransferPipeline()
    del keep


@pytest.mark.parametrize("task,cat,seed", OBJECTS)
def test_own_entry_gives_its_own_part_at_every_pose_and_memory(pipe, tmp_path, task, cat, seed):
    from afford_studio.affordance.memory import AffordanceMemory

    own = AffordanceMemory(tmp_path / "own")
    _add(own, task, cat, seed, MEMORY_POSE)
    crowded = AffordanceMemory(tmp_path / "crowded")
    _add(crowded, task, cat, seed, MEMORY_POSE)
    for c, s in OTHERS[task]:
        if (c, s) != (cat, seed):
            _add(crowded, task, c, s, OTHER_POSE)
    poses = [("hard", 2_900_001, None), ("easy", 2_900_002, (0.05, 0.12, 0.18)), ("easy", 2_900_003, (-0.03, -0.14, -0.2))]
    own_id = f"{cat}-{seed}-{MEMORY_POSE}"
    for level, ns, move in poses:
        sc, _, _, part, truths = _render(task, cat, seed, ns, level=level, move=move)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            alone = pipe.transfer(sc, task, memory=own)
            # the same source among other entries (retrieval may rank another object first at hard noise;
            # the part choice given this source must not see the others)
            among = pipe.transfer(sc, task, memory=crowded, source=own_id)
        for r in (alone, among):
            assert r.source.id == own_id
            w, d, near = wrong_part(r.c3d, truths, part)
            assert not w and near == part and d < 0.02, (level, move, near, d, r.info.get("part_choice"))
        np.testing.assert_allclose(among.c3d, alone.c3d, atol=1e-6)


def test_designated_part_is_honoured_and_a_missing_one_refused(pipe, tmp_path):
    from afford_studio.affordance.memory import AffordanceMemory
    from afford_studio.affordance.static import StaticTransferError

    task, cat, seed = OBJECTS[0]
    mem = AffordanceMemory(tmp_path / "m")
    _add(mem, task, cat, seed, MEMORY_POSE)
    sc, _, _, part, truths = _render(task, cat, seed, 2_900_010)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        top = pipe.transfer(sc, task, memory=mem, part="top drawer")
        third = pipe.transfer(sc, task, memory=mem, part="row 3")
        with pytest.raises(StaticTransferError, match=r"no part of the target matches the designation 'left door'"):
            pipe.transfer(sc, task, memory=mem, part="left door")
    heights = {t.name: t.handle_center[2] for t in truths}
    by_height = sorted(heights, key=heights.get, reverse=True)  # top first
    assert wrong_part(top.c3d, truths, by_height[0])[2] == by_height[0]
    assert wrong_part(third.c3d, truths, by_height[2])[2] == by_height[2]
    assert top.info["part_choice"]["designation"]["row"] == "top"
