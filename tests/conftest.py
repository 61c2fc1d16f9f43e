"""Shared fixtures: a rendering-capable SAPIEN check and temp dirs."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("RERUN_ANALYTICS", "0")
os.environ.setdefault("TQDM_DISABLE", "1")


def pytest_collection_modifyitems(config, items):
    """Every test that asks for a renderer (``render_ok``, directly or through ``workspace``) is marked
    ``render``, so ``-m "not render"`` deselects exactly the tests that would otherwise skip or need Vulkan."""
    for item in items:
        if "render_ok" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.render)


@pytest.fixture(scope="session")
def render_ok():
    from afford_studio.sim.scene import render_available

    ok, reason = render_available()
    if not ok:
        pytest.skip(reason)
    return True


@pytest.fixture(scope="session")
def workspace(tmp_path_factory, render_ok):
    """A small workspace: 2 OpenDoor memory entries from training objects + a demo scene of an unseen one."""
    from afford_studio.affordance.memory import AffordanceMemory
    from afford_studio.assets.splits import task_splits
    from afford_studio.sim.capture import capture_scene
    from afford_studio.sim.tasks import render_task_scene

    root = tmp_path_factory.mktemp("ws")  # noqa: shared by the studio tests
    mem = AffordanceMemory(root / "memory")
    for e in task_splits("OpenDoor", "seen_instance")[:2]:
        ts = render_task_scene(e.task, e.category, e.seed, part=e.part)
        mem.add(e.task, ts.contact, ts.trajectory, ts.scene, category=e.category, object_id=e.object_id, split=e.split, part=e.part)
    target = task_splits("OpenDoor", "unseen_instance")[0]
    capture_scene("OpenDoor", target.category, target.seed, root / "scenes" / "demo", noise_seed=1, part=target.part)
    return root


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """One torch thread per test: on 2 shared cores OpenMP spin-waiting makes 2 threads 10-40x slower."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="session")
def tiny_policy(workspace, tmp_path_factory):
    """A tiny afforddp policy trained for a few steps on synthetic episodes, installed once as the shared
    workspace's OpenDoor checkpoint (the studio tests sample and roll it out)."""
    from afford_studio.policy.config import tiny_config
    from afford_studio.policy.synthetic import write_synthetic_zarr
    from afford_studio.policy.train import train_policy

    out = workspace / "checkpoints" / "OpenDoor"
    d = tmp_path_factory.mktemp("policy")
    data = write_synthetic_zarr(d / "syn.zarr", n_episodes=3, n_points=64)
    train_policy(tiny_config("afforddp", max_steps=20, checkpoint_every=20), data, out, progress=False)
    return out
