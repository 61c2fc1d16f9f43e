"""Recompute RULE.md's verdict from the dev files here and the shipped checkpoint's (B) in ../floor-hinge/:
`python docs/results/tilt-front-family/rule.py > docs/results/tilt-front-family/rule.out` from the repository root."""
import gzip
import json
from pathlib import Path

HERE = Path(__file__).parent
BASE = HERE.parent / "floor-hinge"
CELLS = ["lowflap", "dish", "unseencat"]
LOWFLAP_MIN = {"C": 8, "D": 11}  # C has low flaps left out, D trained on them (B: 11)


def episodes(path: Path) -> list[dict]:
    return json.load(gzip.open(path))["episodes"]


def wins(eps: list[dict]) -> int:
    return sum(bool(e["success"]) for e in eps)


base = {c: episodes(BASE / f"dev_B_{c}.json.gz") for c in CELLS}
print("B (shipped): " + ", ".join(f"{c} {wins(base[c])}/{len(base[c])}" for c in CELLS))
ok_names, score = [], {}
for name in "C":  # D was dropped before any run (RULE.md, amendment)
    cand = {c: episodes(HERE / f"dev_{name}_{c}.json.gz") for c in CELLS if (HERE / f"dev_{name}_{c}.json.gz").exists()}
    if len(cand) < len(CELLS):
        print(f"{name}: dev files missing")
        continue
    tilt = HERE / f"dev_{name}_tilt.json.gz"
    extra = f", tilt fronts {wins(episodes(tilt))}/15 (trained on; no criterion)" if tilt.exists() else ""
    print(f"{name}: " + ", ".join(f"{c} {wins(cand[c])}/{len(cand[c])}" for c in CELLS) + extra)
    ok1 = wins(cand["dish"]) >= 6
    ok2 = wins(cand["unseencat"]) >= 14
    ok3 = wins(cand["lowflap"]) >= LOWFLAP_MIN[name]
    # 4: every episode the floor member did not act in equals B's (success and max opening)
    ok4 = all(x["spec"]["seed"] == y["spec"]["seed"] and x["success"] == y["success"]
              and abs(x["max_opening"] - y["max_opening"]) < 1e-9
              for c in CELLS for x, y in zip(base[c], cand[c]) if y.get("route") != "floor_hinge")
    print(f"  1 dishwashers >= 6: {ok1}; 2 unseen category >= 14: {ok2}; "
          f"3 low flaps >= {LOWFLAP_MIN[name]}: {ok3}; 4 episodes off the floor route equal B's: {ok4}")
    score[name] = (wins(cand["dish"]), wins(cand["lowflap"]), name == "D")
    if ok1 and ok2 and ok3 and ok4:
        ok_names.append(name)
if ok_names:
    best = max(ok_names, key=lambda k: score[k])
    print(f"ADOPT {best}")
else:
    print("KEEP B (the shipped checkpoint)")
