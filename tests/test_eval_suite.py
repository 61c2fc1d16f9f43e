"""``afford-studio eval-suite`` end to end on a tiny checkpoint (physics only, a few control steps):
checkpoint discovery by pattern, skipped cells, the ablation reusing the AffordDP episodes, resume,
JSON + Markdown output."""

from __future__ import annotations

import json
import os

import pytest


@pytest.fixture(scope="module")
def ckpt_root(tmp_path_factory):
    import torch

    from afford_studio.policy.config import tiny_config
    from afford_studio.policy.synthetic import write_synthetic_zarr
    from afford_studio.policy.train import train_policy

    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("suite")
    data = write_synthetic_zarr(root / "syn.zarr", n_episodes=3, n_points=64, seed=1)
    run = root / "unified" / "OpenDoor" / "afforddp"
    train_policy(tiny_config("afforddp", max_steps=4, checkpoint_every=4), data, run, device="cpu", progress=False)
    return root


def test_suite_runs_found_cells_and_writes_tables(ckpt_root, tmp_path, capsys):
    from afford_studio.cli import main

    out = tmp_path / "suite"
    # a DP3 run folder whose training has not written a policy yet does not count as a checkpoint
    (ckpt_root / "unified" / "OpenDoor" / "dp3" / "checkpoints").mkdir(parents=True, exist_ok=True)
    args = ["eval-suite", "--checkpoints", str(ckpt_root), "--out", str(out), "--tables", "unified", "ablation",
            "--tasks", "OpenDoor", "--episodes", "2", "--affordance", "gt", "--max-steps", "4", "--render", "off",
            "--backend", "serial", "--no-progress"]
    main(args)
    rep = json.loads((out / "suite.json").read_text())
    cells = {c["id"]: c for c in rep["cells"]}
    ran = [c for c in rep["cells"] if not c.get("skipped")]
    skipped = [c for c in rep["cells"] if c.get("skipped")]
    # unified: AffordDP x 3 splits ran, DP3 has no checkpoint; ablation: contact skipped, the other two ran
    assert len(ran) == 9 and len(skipped) == 6
    assert all(c["rate"]["n"] == 2 for c in ran)
    for s in ("seen_instance", "unseen_instance", "unseen_category"):
        aff = cells[f"unified/OpenDoor/afforddp/{s}/easy"]
        guided = cells[f"ablation/OpenDoor/afforddp/{s}/easy"]
        plain = cells[f"ablation/OpenDoor/contact_traj/{s}/easy"]
        assert aff["guidance"] == "on" and plain["guidance"] == "off"  # paired: same eta = 1 sampler, guidance disabled
        assert guided["episodes"] == aff["episodes"]  # the "+ guidance" row is the AffordDP run itself
        assert [e["spec"]["seed"] for e in aff["episodes"]] == [500_000, 500_001]  # disjoint from demo seeds
        assert aff["paper"] is not None
    md = (out / "suite.md").read_text()
    assert "## Unified" in md and "## Ablation" in md and "| OpenDoor | AffordDP (paper) | 74.4 | 52.5 | 26.7 |" in md
    assert "not run: unified OpenDoor dp3" in md
    # resume: a second call reuses every finished cell
    capsys.readouterr()
    main(args)
    assert capsys.readouterr().out.count("already done") == 9
    # a later call for one table keeps the other table's finished cells in suite.json and suite.md
    main(args[:6] + ["unified"] + args[8:])
    rep2 = json.loads((out / "suite.json").read_text())
    assert {c["id"] for c in rep2["cells"] if not c.get("skipped")} == {c["id"] for c in ran}
    assert "## Ablation" in (out / "suite.md").read_text()
    # the unified table alone first, the ablation later: its "+ guidance" row still reuses those episodes
    out2 = tmp_path / "suite2"
    args2 = [str(out2) if a == str(out) else a for a in args]
    main(args2[:6] + ["unified"] + args2[8:])
    capsys.readouterr()
    main(args2[:6] + ["ablation"] + args2[8:])
    printed = capsys.readouterr().out
    cells2 = {c["id"]: c for c in json.loads((out2 / "suite.json").read_text())["cells"]}
    for s in ("seen_instance", "unseen_instance", "unseen_category"):  # records hold wall times: equal = reused
        assert cells2[f"ablation/OpenDoor/afforddp/{s}/easy"]["episodes"] == cells2[f"unified/OpenDoor/afforddp/{s}/easy"]["episodes"]
    assert len({c for c in cells2 if not cells2[c].get("skipped")}) == 9 and "already done" not in printed
