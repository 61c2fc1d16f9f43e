"""Success-rate statistics, the paper-layout Markdown tables, the spatial map, and the eval CLI end to end
(with the scripted oracle, physics only)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from afford_studio.eval.stats import PAPER, Rate, canonical_task, paper_value, wilson_interval
from afford_studio.eval.tables import make_cell, rate_of, suite_markdown


def test_wilson_interval_known_values():
    # reference values of the Wilson score interval (z = 1.96)
    lo, hi = wilson_interval(16, 30)
    assert lo == pytest.approx(0.3614, abs=1e-3) and hi == pytest.approx(0.6977, abs=1e-3)
    lo, hi = wilson_interval(0, 30)
    assert lo == 0.0 and hi == pytest.approx(0.1135, abs=1e-3)
    lo, hi = wilson_interval(30, 30)
    assert hi == 1.0 and lo == pytest.approx(0.8865, abs=1e-3)
    lo, hi = wilson_interval(170, 1000)
    assert lo < 0.17 < hi and hi - lo < 0.05
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError):
        wilson_interval(3, 2)
    # symmetric: k/n and (n-k)/n mirror each other
    a, b = wilson_interval(7, 30), wilson_interval(23, 30)
    assert a[0] == pytest.approx(1 - b[1]) and a[1] == pytest.approx(1 - b[0])


def test_rate_format_and_errors():
    r = rate_of([{"success": True}, {"success": False}, {"success": True, "error": "boom"}, {"success": True}])
    assert (r.successes, r.n, r.errors) == (2, 4, 1)  # a crashed episode is a failure
    assert r.fmt().startswith("50.0 [") and "(2/4)" in r.fmt() and "1 err" in r.fmt()
    assert math.isnan(Rate(0, 0).rate) and Rate(0, 0).fmt().startswith("n/a")
    d = Rate(3, 10).to_dict()
    assert d["rate"] == 0.3 and len(d["ci95"]) == 2


def test_paper_numbers_and_cells():
    assert canonical_task("pull_drawer") == "PullDrawer" and canonical_task("opendoor") == "OpenDoor"
    assert paper_value("object_specific", "OpenDoor", "AffordDP", 1) == 53.3
    assert paper_value("unified", "PullDrawer", "DP3", 2) == 3.3
    assert paper_value("ablation", "OpenDoor", "+ trajectory", 0) == 71.6
    c = make_cell("object_specific", "OpenDoor", "afforddp", "seen_instance", "median", Rate(16, 30))
    assert c["paper"] == 53.3
    c2 = make_cell("unified", "PullDrawer", "dp3", "unseen_category", "easy", Rate(1, 30))
    assert c2["paper"] == 3.3
    c3 = make_cell("ablation", "OpenDoor", "contact", "unseen_instance", "easy", Rate(10, 30))
    assert c3["paper"] == 42.5
    md = suite_markdown([c, c2, c3])
    assert "## Object-specific" in md and "## Unified" in md and "## Ablation" in md
    assert "| OpenDoor | AffordDP (ours) | - | 53.3 [36.1, 69.8] (16/30) | - |" in md
    assert "| OpenDoor | AffordDP (paper) | 90.0 | 53.3 | 50.0 |" in md
    assert "| contact only (paper) | 72.2 | 42.5 | 17.8 |" in md
    assert PAPER["spatial"]["PullDrawer"]["AffordDP"] == (170, 1000)


def test_spatial_plot(tmp_path):
    from afford_studio.eval.spatial import plot_spatial_map, sample_positions

    xy = sample_positions(200, (0.9, 0.0), (0.1, 0.2), seed=3)
    assert xy.shape == (200, 2) and np.all(np.abs(xy - [0.9, 0.0]) <= [0.1, 0.2])
    np.testing.assert_array_equal(xy, sample_positions(200, (0.9, 0.0), (0.1, 0.2), seed=3))
    ok = xy[:, 1] > 0
    png = plot_spatial_map(xy, ok, tmp_path / "m.png", demo_positions=xy[:5], title="t")
    from PIL import Image

    with Image.open(png) as im:
        assert im.size[0] > 300 and im.size[1] > 300
    with pytest.raises(ValueError):
        plot_spatial_map(xy, ok[:-1], tmp_path / "bad.png")


def test_eval_cli_oracle(tmp_path):
    """`afford-studio eval` with the scripted oracle writes the JSON report and the Markdown row."""
    from afford_studio.cli import main

    out = tmp_path / "ev.json"
    md = tmp_path / "ev.md"
    main(["eval", "--task", "PullDrawer", "--controller", "oracle", "--affordance", "gt", "--episodes", "2",
          "--backend", "serial", "--render", "off", "--json", str(out), "--markdown", str(md), "--no-progress"])
    rep = json.loads(out.read_text())
    assert rep["cell"]["rate"]["successes"] == 2 and rep["cell"]["rate"]["n"] == 2
    from afford_studio.eval.commands import EVAL_SEED

    assert [e["spec"]["seed"] for e in rep["episodes"]] == [EVAL_SEED, EVAL_SEED + 1]
    assert [e["spec"]["category"] for e in rep["episodes"]] == ["drawer_cabinet", "drawer_cabinet"]
    assert "| PullDrawer | oracle | seen_instance | easy | 100.0" in md.read_text()


def test_spatial_map_cli_oracle(tmp_path):
    from afford_studio.cli import main

    png = tmp_path / "sp.png"
    main(["spatial-map", "--task", "PullDrawer", "--controller", "oracle", "--affordance", "gt", "--positions", "3",
          "--half-extent", "0.03", "0.05", "--demo-seeds", "4", "--backend", "serial", "--render", "off", "--out", str(png),
          "--no-progress"])
    rep = json.loads(png.with_suffix(".json").read_text())
    assert rep["n"] == 3 and len(rep["positions"]) == 3 and len(rep["demo_positions"]) == 4
    assert rep["successes"] >= 2  # the expert copes with a few cm of displacement
    assert png.is_file()


def test_suite_dry_run_lists_missing_checkpoints(tmp_path, capsys):
    from afford_studio.cli import main

    main(["eval-suite", "--checkpoints", str(tmp_path / "none"), "--out", str(tmp_path / "s"), "--dry-run"])
    out = capsys.readouterr().out
    assert out.count("no checkpoint at") == 2 * 2 * 3 + 2 * 2 * 3 + 3 * 3  # every cell of the three tables


def test_paper_reference_follows_the_evaluation_setting():
    """seen_instance over the split's objects is the unified table's column (the shipped checkpoints are
    unified); only a run on one seen object compares with the object-specific table; the row says which."""
    from afford_studio.eval.commands import auto_table
    from afford_studio.eval.tables import single_markdown

    assert auto_table("auto", "seen_instance", None) == "unified"
    assert auto_table("auto", "seen_instance", [("drawer_cabinet", 0)] * 4) == "object_specific"
    assert auto_table("auto", "unseen_instance", [("drawer_cabinet", 100)]) == "unified"
    assert auto_table("auto", "seen_instance", [("drawer_cabinet", 0), ("base_cabinet", 0)]) == "unified"
    assert auto_table("ablation", "seen_instance", None) == "ablation"
    cell = make_cell(auto_table("auto", "seen_instance", None), "PullDrawer", "afforddp", "seen_instance", "easy", Rate(3, 5))
    assert cell["paper"] == PAPER["unified"]["PullDrawer"]["AffordDP"][0] == 90.0
    assert "| Paper (unified) |" in single_markdown(cell) and "| 90.0 |" in single_markdown(cell)
    one = make_cell(auto_table("auto", "seen_instance", [("drawer_cabinet", 0)]), "PullDrawer", "afforddp", "seen_instance",
                    "easy", Rate(3, 5))
    assert one["paper"] == 80.0 and "| Paper (object-specific) |" in single_markdown(one)


def test_one_network_rule():
    from afford_studio.policy.variants import default_guidance, same_network, sharing_network, uses_affordance

    assert same_network("afforddp", "contact_traj") and not same_network("afforddp", "contact")
    assert sharing_network("afforddp") == ["afforddp", "contact_traj"] and sharing_network("dp3") == ["dp3"]
    assert default_guidance("afforddp") == "on" and default_guidance("contact_traj") == "off"
    assert default_guidance("contact") == "none" and default_guidance("dp3") == "none"
    assert not uses_affordance("dp3") and uses_affordance("contact")


def test_suite_rows_add_a_named_row_per_checkpoint_folder():
    from afford_studio.eval.suite import suite_cells

    cells = suite_cells(("unified",), ("PullDrawer",), "easy", rows=("dp3", "afforddp", "afforddp_centric"))
    assert [c.variant for c in cells[::3]] == ["dp3", "afforddp", "afforddp_centric"]
    assert {c.network for c in cells if c.variant == "afforddp_centric"} == {"afforddp_centric"}
    row = make_cell("unified", "PullDrawer", "afforddp", "unseen_category", "easy", Rate(20, 30), row="afforddp_centric")
    plain = make_cell("unified", "PullDrawer", "afforddp", "unseen_category", "easy", Rate(3, 30))
    md = suite_markdown([row, plain], rows=("afforddp", "afforddp_centric"))
    assert "| PullDrawer | afforddp_centric (ours) | - | - | 66.7 [48.8, 80.8] (20/30) |" in md
    assert "| PullDrawer | AffordDP (ours) | - | - | 10.0 [3.5, 25.6] (3/30) |" in md
    assert md.count("AffordDP (paper)") == 2  # one per task; a named row has no paper row of its own
