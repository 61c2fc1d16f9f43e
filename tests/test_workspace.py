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
