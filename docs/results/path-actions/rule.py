"""RULE.md applied to this folder's dev files: per-cell successes of the shipped policy and a candidate
(``path`` or ``prog``), then ADOPT or KEEP. Usage: python rule.py [path|prog]"""
import gzip
import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
FAMILIES = HERE.parent / "families-protocol"  # the shipped policy's six cells of 2026-12-20, same seeds
CELLS = ["wide", "lowflap", "dish", "seen", "unseen", "unseencat", "sink", "tall", "mixed"]


def successes(path: Path) -> int:
    return json.load(gzip.open(path))["cell"]["rate"]["successes"]


name = sys.argv[1] if len(sys.argv) > 1 else "prog"
base = {c: successes(HERE / f"dev_shipped_{c}.json.gz") if c in ("sink", "tall", "mixed")
        else successes(FAMILIES / f"dev_base_{c}.json.gz") for c in CELLS}
cand = {c: successes(HERE / f"dev_{name}_{c}.json.gz") for c in CELLS}
print("shipped", base, sum(base.values()))
print(name, cand, sum(cand.values()))
ok = sum(cand.values()) >= sum(base.values()) + 5 and all(cand[c] >= base[c] - 2 for c in ("seen", "unseen", "unseencat"))
print("ADOPT" if ok else "KEEP")
