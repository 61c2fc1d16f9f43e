"""CloseDrawer, the task added through the registry alone: its spec, its open start, its success test, its
ground-truth affordance (contact on the open drawer's front, path inward) and the expert closing drawers."""

from __future__ import annotations

import numpy as np
import pytest

from afford_studio.assets.splits import TASKS, default_task, task_splits
from afford_studio.demos.expert import run_expert
from afford_studio.sim.scene import SimConfig
from afford_studio.sim.tasks import TaskEnv
from afford_studio.tasks import get_task, tasks_of_kind

OFF = SimConfig(render="off")


def test_registered_after_the_opening_tasks():
    spec = get_task("close_drawer")
    assert TASKS.index("CloseDrawer") > TASKS.index("PullDrawer")
    assert (spec.kind, spec.goal, spec.threshold, spec.needs_grasp, spec.initial_opening) == ("drawer", "close", 0.02, False,
                                                                                            (0.15, 0.25))
    assert spec.splits == get_task("PullDrawer").splits and spec.paper == {}
    assert tasks_of_kind("drawer") == ("PullDrawer", "CloseDrawer")
    assert default_task("drawer_cabinet") == "PullDrawer"  # a drawer's default task stays the first one registered
    assert [e.task for e in task_splits("CloseDrawer", "seen_instance")] == ["CloseDrawer"] * 5


def test_starts_open_by_a_seeded_draw_and_leaves_the_noise_alone():
    e = task_splits("CloseDrawer", "seen_instance")[0]
    env = TaskEnv("CloseDrawer", e, "easy", seed=0, sim_config=OFF)
    pull = TaskEnv("PullDrawer", task_splits("PullDrawer", "seen_instance")[0], "easy", seed=0, sim_config=OFF)
    openings = []
    for s in (3, 4, 3):
        env.reset(seed=s, with_points=False)
        pull.reset(seed=s, with_points=False)
        openings.append(env.part_opening())
        assert env.part_opening() == pytest.approx(env.initial_opening, abs=1e-6)
        assert 0.15 <= env.initial_opening <= 0.25
        # the same object and robot noise as the opening task on the same seed: only the drawer differs
        assert env.noise_sample == pull.noise_sample and pull.part_opening() == 0.0
    assert openings[0] == openings[2] != openings[1]
    assert not env.success()  # open at the start
    env.close()
    pull.close()


def test_ground_truth_affordance_is_on_the_open_front_and_runs_inward():
    e = task_splits("CloseDrawer", "seen_instance")[1]
    env = TaskEnv("CloseDrawer", e, "easy", seed=0, sim_config=OFF)
    env.reset(seed=7, with_points=False)
    part, R, t = env.part_ann, env.object_pose[:3, :3], env.object_pose[:3, 3]
    closed = R @ np.asarray(part.contact) + t
    axis = R @ np.asarray(part.axis)  # the drawer's opening direction, world frame
    c, traj = env.gt_contact(), env.gt_trajectory()
    assert np.allclose(c, closed + axis * env.initial_opening, atol=1e-9)  # on the handle where the drawer is now
    assert np.allclose(traj[0], c) and np.allclose(traj[-1], closed, atol=1e-9)  # from there back to closed
    steps = np.diff(traj, axis=0)
    assert np.all(steps @ axis < 0)  # every step inward
    # the grasp target moved out with the drawer, and the grip box the success test watches with it
    G = env.grasp_pose()
    assert np.allclose(G[:3, 3], R @ np.asarray(part.grasp_center) + t + axis * env.initial_opening, atol=1e-9)
    box_c, _, _ = env.handle_box_world()
    assert np.allclose(box_c, R @ np.asarray(part.handle.center) + t + axis * env.part_opening(), atol=1e-6)
    env.close()


def test_success_is_closed_within_two_centimetres_without_a_grasp():
    e = task_splits("CloseDrawer", "seen_instance")[0]
    env = TaskEnv("CloseDrawer", e, "easy", seed=0, sim_config=OFF)
    env.reset(seed=1, with_points=False)
    for opening, ok in ((0.03, False), (0.015, True)):
        q = env.obj.get_qpos().copy()
        q[env._jidx] = env.part_ann.lower + opening
        env.obj.set_qpos(q)
        env.obj.set_qvel(np.zeros_like(q))
        env.step(env.sim.qpos)
        assert env.success() is ok, (opening, env.part_opening())
        assert not env.grasped()
    env.close()


@pytest.mark.parametrize("category,seed,level", [("drawer_cabinet", 0, "easy"), ("base_cabinet", 1, "hard"),
                                                 ("kitchen_island", 0, "median"), ("oven", 1, "easy")])
def test_expert_closes_the_drawer(category, seed, level):
    e = next(x for x in task_splits("CloseDrawer") if (x.category, x.seed) == (category, seed))
    env = TaskEnv("CloseDrawer", e, level, seed=0, sim_config=OFF)
    res = run_expert(env, reset_seed=11)
    assert res.plan is not None, res.error
    assert res.success and res.final_success, (category, res.opening, res.error)
    assert env.initial_opening >= 0.15 and res.opening <= 0.02
    assert res.success_step >= res.plan.pull_index  # closed by the push, not at the start
    A = res.plan.actions
    assert np.all(A[res.plan.pull_index:, 7:] == 0.0)  # the gripper stays shut on the handle while pushing
    env.close()
