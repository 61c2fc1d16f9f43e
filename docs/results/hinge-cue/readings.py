"""Hinge readings of eval cells' first transfers against the truth (the part's joint axis).

Usage: python readings.py OUT.tsv CELL.json.gz [CELL.json.gz ...]
Each CELL is an `afford-studio eval ... --max-steps 1 --json` output (the transfer runs, the rollout stops
after one step). Per episode with a horizontal target bar: object, part, the truth ("side" for a vertical
joint axis, "drop" for a horizontal one), the transfer's reading ("side" = hinged across its bar), the
reading the ratio alone made before (1.55) and the reading of ``dynamic.hinge_across_bar``'s rule, both from
the panel ratio and the bar offset logged (the same numbers the transfer reads), and the contact error."""
import gzip
import json
import sys

import numpy as np

from afford_studio.affordance.dynamic import PORTRAIT_SIDE_HINGE, SIDE_CLEAR_OFFSET, TALL_SIDE_HINGE
from afford_studio.assets.cache import get_asset


def rule(ratio: float, offset: float) -> str:
    """The reading ``dynamic.hinge_across_bar`` makes of a horizontal bar's panel (the shipped constants)."""
    side = ratio >= TALL_SIDE_HINGE or (ratio >= PORTRAIT_SIDE_HINGE and offset >= SIDE_CLEAR_OFFSET)
    return "side" if side else "drop"


def old_rule(ratio: float, offset: float) -> str:
    """The reading before the bar's offset was a cue: the ratio alone, at 1.55."""
    return "side" if ratio >= 1.55 else "drop"

rows = []
for path in sys.argv[2:]:
    d = json.load(gzip.open(path) if path.endswith(".gz") else open(path))
    for e in d["episodes"]:
        sp, tr = e["spec"], e.get("transfer") or {}
        art = tr.get("articulation") or {}
        if "panel_ratio" not in art:
            continue  # a vertical bar (or no arc): no across-bar question
        part = get_asset(sp["category"], sp["instance"]).parts[sp["part"]]
        truth = "side" if abs(part.axis[2]) > 0.7 else "drop"
        read = "side" if art.get("hinge") == "across_bar" else "drop"
        off = art.get("bar_offset", float("nan"))
        rows.append((path.split("/")[-1], f"{sp['category']}-{sp['instance']}", sp["part"], truth, read,
                     old_rule(art["panel_ratio"], off), rule(art["panel_ratio"], off), art["panel_ratio"], off,
                     e.get("contact_error")))
with open(sys.argv[1], "w") as f:
    f.write("cell\tobject\tpart\ttruth\tread\told_rule\trule\tpanel_ratio\tbar_offset\tcontact_error\n")
    for r in rows:
        f.write("\t".join(str(x) for x in r) + "\n")
for t in ("side", "drop"):
    sel = [r for r in rows if r[3] == t]
    if sel:
        pr, bo = np.array([r[7] for r in sel]), np.array([r[8] for r in sel])
        print(f"truth {t}: n={len(sel)}; read wrong in the run {sum(r[4] != t for r in sel)}, by the old rule "
              f"{sum(r[5] != t for r in sel)}, by the rule {sum(r[6] != t for r in sel)}; "
              f"ratio {pr.min():.2f}-{pr.max():.2f}, offset {np.nanmin(bo):.3f}-{np.nanmax(bo):.3f}")
