"""Shipped checkpoints replace an older unchanged copy in the workspace, never a user's own files."""

from __future__ import annotations

from afford_studio.workspace import _stale_copy


def _ckpt(d, tag):
    d.mkdir(parents=True)
    (d / "policy.json").write_text(f'{{"step": {tag}}}')
    (d / "policy.safetensors").write_bytes(b"w" * 8)
    return d


def test_stale_copy_only_for_unchanged_older_releases(tmp_path):
    shipped = _ckpt(tmp_path / "ship", 2)
    assert not _stale_copy(shipped, _ckpt(tmp_path / "same", 2))  # already the shipped one
    assert _stale_copy(shipped, _ckpt(tmp_path / "old", 1))  # an older release: replace
    retrained = _ckpt(tmp_path / "retrained", 2)  # same config, other weights (a new training set)
    (retrained / "policy.safetensors").write_bytes(b"v" * 8)
    assert _stale_copy(shipped, retrained)
    mine = _ckpt(tmp_path / "mine", 1)
    (mine / "checkpoints").mkdir()  # a user's own training run lives here: keep it
    assert not _stale_copy(shipped, mine)


def test_a_routed_release_replaces_the_plain_copy_before_it(tmp_path):
    """A release that adds member folders (routes.json + vertical_hinge/) replaces an unchanged copy of the
    one-policy release; the copy is current once it holds the whole tree; a user's file anywhere keeps it."""
    import shutil

    shipped = _ckpt(tmp_path / "ship", 2)
    old = tmp_path / "old"
    shutil.copytree(shipped, old)
    (shipped / "routes.json").write_text("{}")
    _ckpt(shipped / "vertical_hinge", 7)
    assert _stale_copy(shipped, old)  # the top files are the same, the release has new ones
    current = tmp_path / "current"
    shutil.copytree(shipped, current)
    assert not _stale_copy(shipped, current)
    (current / "vertical_hinge" / "policy.json").write_text('{"step": 6}')  # an older member
    assert _stale_copy(shipped, current)
    (current / "vertical_hinge" / "notes.txt").write_text("mine")
    assert not _stale_copy(shipped, current)
    mine = tmp_path / "mine"
    shutil.copytree(old, mine)
    (mine / "elsewhere").mkdir()
    (mine / "elsewhere" / "policy.json").write_text("{}")  # a shipped name in a folder the release lacks
    assert not _stale_copy(shipped, mine)
    linked = tmp_path / "linked"
    shutil.copytree(old, linked)
    (linked / "routes.json").symlink_to(tmp_path / "ship" / "routes.json")  # a link: not a copy prepare made
    assert not _stale_copy(shipped, linked)


def test_prepare_writes_a_demo_store_the_workspace_policy_runs_on(tmp_path, render_ok, monkeypatch):
    """prepare's demonstration store: scripted-expert OpenDoor episodes recorded with the workspace OpenDoor
    policy's points per cloud and camera (so the Demos tab's predictions view runs it on them); a second call
    keeps the store without rendering anything."""
    import shutil

    import numpy as np

    from afford_studio.data.layout import inspect_store
    from afford_studio.pipelines import predict_episode
    from afford_studio.policy.checkpoint import load_policy
    from afford_studio.workspace import DEMO_STORE, SHIPPED_CHECKPOINTS, prepare_demo_store

    ckpt = tmp_path / "checkpoints" / "OpenDoor"
    shutil.copytree(SHIPPED_CHECKPOINTS / "OpenDoor", ckpt)
    policy = load_policy(ckpt, device="cpu")
    out = prepare_demo_store(tmp_path, episodes=1, progress=False)
    assert out == tmp_path / DEMO_STORE
    layout = inspect_store(out)
    assert layout.n_episodes == 1 and layout.ours
    assert layout.shapes["point_cloud"][1] == policy.cfg.input_points
    assert list(layout.attrs["obs_resolution"]) == [640, 480]  # the shipped policy's camera
    info = layout.attrs["episodes"][0]
    assert info["task"] == "OpenDoor" and info["split"] == "seen_instance"
    preds = predict_episode(policy, out, 0)
    L = int(layout.ends[0])
    assert [c.start for c in preds.chunks] == list(range(0, L, policy.cfg.n_action))
    assert all(np.isfinite(c.error["guided"]) for c in preds.chunks)

    import afford_studio.data.collect as collect

    def no_render(*a, **k):
        raise AssertionError("a prepared store is collected again")

    monkeypatch.setattr(collect, "collect_demos", no_render)
    assert prepare_demo_store(tmp_path, episodes=1, progress=False) == out
