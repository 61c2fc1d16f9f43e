"""Recompute RULE.md's verdict from the dev files here and the baseline's in ../reach-position-first/."""
import gzip
import json
from pathlib import Path

HERE = Path(__file__).parent
BASE = HERE.parent / "reach-position-first"
CELLS = ["wide", "lowflap", "dish", "sink", "tall", "mixed", "seen", "unseen", "unseencat"]


def count(path: Path) -> tuple[int, int]:
    r = json.load(gzip.open(path))["cell"]["rate"]
    return r["successes"], r["n"]


base = {c: count(BASE / f"dev_od_pf3_{c}.json.gz") for c in CELLS}
cand = {c: count(HERE / f"dev_routed_{c}.json.gz") for c in CELLS}
for c in CELLS:
    print(f"{c:10s} n={base[c][1]:2d} baseline {base[c][0]:2d}  routed {cand[c][0]:2d}  ({cand[c][0] - base[c][0]:+d})")
tb, tc = sum(v[0] for v in base.values()), sum(v[0] for v in cand.values())
ok1 = tc >= tb + 5
ok2 = all(cand[c][0] >= base[c][0] - 2 for c in CELLS)
ok3 = cand["unseencat"][0] >= base["unseencat"][0] - 2
print(f"total baseline {tb}, routed {tc}; criteria: total>=+5 {ok1}, no cell -3 or worse {ok2}, unseen category {ok3}")
print("ADOPT" if ok1 and ok2 and ok3 else "KEEP")
