"""The scripted expert opens every category's part with a physical friction grasp (physics only)."""

from __future__ import annotations

import numpy as np
import pytest

from afford_studio.assets.catalog import CATEGORIES, get_asset
from afford_studio.assets.splits import target_part
from afford_studio.data.recorder import demo_trajectory, resample_path
from afford_studio.demos.expert import ExpertConfig, ScriptedExpert, run_expert
from afford_studio.sim.scene import SimConfig
from afford_studio.sim.tasks import TaskEnv
from afford_studio.tasks import get_task

CASES = [(c, "OpenDoor" if CATEGORIES[c].kinds[0] == "door" else "PullDrawer") for c in CATEGORIES]
CASES += [("oven", "PullDrawer"), ("base_cabinet", "OpenDoor")]


@pytest.mark.parametrize("category,task", CASES)
def test_expert_succeeds_on_each_category(category, task):
    env = TaskEnv(task, (category, 0), "easy", seed=0, sim_config=SimConfig(render="off"))
    res = run_expert(env, reset_seed=11)
    assert res.plan is not None, res.error
    assert res.success, (category, task, res.opening, res.grasped, res.error)
    assert env.part_opening() >= get_task(task).threshold * 0.98
    # small joint motion per control step: densified by the planner
    A = res.plan.actions
    assert np.abs(np.diff(A[:, :7], axis=0)).max() <= ExpertConfig().max_joint_step + 1e-9
    assert A.shape[1] == 9 and np.all(A[res.plan.pull_index :, 7:] == 0.0)
    # the object was moved by the gripper, not teleported: the robot still holds the handle
    assert env.grasped()


def test_failed_grasp_is_detected():
    env = TaskEnv("PullDrawer", ("drawer_cabinet", 0), "easy", seed=0, sim_config=SimConfig(render="off"))
    env.reset(seed=0)
    plan = ScriptedExpert().plan(env)
    for t, a in enumerate(plan.actions):
        a = a.copy()
        a[7:] = 0.04  # never close the gripper
        env.step(a)
    assert env.part_opening() < get_task("PullDrawer").threshold
    assert not env.success()


def test_trajectory_resampling():
    path = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0]], dtype=float)
    r = resample_path(path, 5)
    assert np.allclose(r, [[0, 0, 0], [0.5, 0, 0], [1, 0, 0], [1, 0.5, 0], [1, 1, 0]])
    c = np.array([5.0, 5.0, 5.0])
    tau = demo_trajectory(path, c, 8)
    assert tau.shape == (8, 3) and np.allclose(tau[0], c) and np.allclose(tau[-1], c + [1, 1, 0])
    line = demo_trajectory(np.array([[0, 0, 0], [0.1, 0, 0], [0.4, 0, 0]]), np.zeros(3), 8)
    assert np.allclose(np.diff(line[:, 0]), 0.4 / 7)  # uniform in arc length, whatever the input spacing
