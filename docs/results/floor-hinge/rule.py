"""Recompute RULE.md's verdict from the dev files here and the baseline's in ../routed-opendoor/:
`python docs/results/floor-hinge/rule.py > docs/results/floor-hinge/rule.out` from the repository root."""
import gzip
import json
from pathlib import Path

HERE = Path(__file__).parent
BASE = HERE.parent / "routed-opendoor"
CELLS = ["lowflap", "dish", "unseencat"]


def episodes(path: Path) -> list[dict]:
    return json.load(gzip.open(path))["episodes"]


def wins(eps: list[dict]) -> int:
    return sum(bool(e["success"]) for e in eps)


base = {c: episodes(BASE / f"dev_routed_{c}.json.gz") for c in CELLS}
verdicts = {}
for name in "AB":
    cand = {c: episodes(HERE / f"dev_{name}_{c}.json.gz") for c in CELLS}
    for c in CELLS:
        print(f"{name} {c:10s} n={len(base[c]):2d} baseline {wins(base[c]):2d}  candidate {wins(cand[c]):2d}")
    drop = wins(cand["lowflap"]) + wins(cand["dish"])
    ok1 = drop >= wins(base["lowflap"]) + wins(base["dish"]) + 5
    ok2 = wins(cand["unseencat"]) >= wins(base["unseencat"])
    # 3: every episode the floor member did not act in equals the baseline's (success and max opening)
    ok3 = all(x["spec"]["seed"] == y["spec"]["seed"] and x["success"] == y["success"]
              and abs(x["max_opening"] - y["max_opening"]) < 1e-9
              for c in CELLS for x, y in zip(base[c], cand[c]) if y.get("route") != "floor_hinge")
    routed = sum(y.get("route") == "floor_hinge" for c in CELLS for y in cand[c])
    print(f"{name}: low flaps + dishwashers {drop} (>= 12: {ok1}), unseen category (>= 14: {ok2}), "
          f"the {sum(len(v) for v in cand.values()) - routed} episodes not routed to the floor member unchanged: {ok3}")
    verdicts[name] = (ok1 and ok2 and ok3, drop)
best = max(verdicts, key=lambda k: verdicts[k][1])
print(f"more successes on low flaps + dishwashers: {best}; " + ("ADOPT " + best if verdicts[best][0] else "KEEP the shipped checkpoint"))
