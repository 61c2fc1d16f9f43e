"""RULE.md applied to this folder's dev files (or those of a folder given as the first argument).

Criterion 1 for the candidates pf (first), pf2 (second) and pf3 (third): each task's total against the
shipped policy's recorded dev counts, no cell down by more than 2; the qualifying candidate with the highest
two-task total wins (the earliest on a tie). Criterion 2 for path actions (files path_<cell>), against the
winner (or the recorded counts when none qualifies). Prints the tables, then WINNER <name|none> and, when
the path files are all there, PATH ADOPT or PATH KEEP."""
import gzip
import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
DEV = Path(sys.argv[1]) if len(sys.argv) > 1 else HERE
RESULTS = HERE.parent
OD = ["wide", "lowflap", "dish", "seen", "unseen", "unseencat", "sink", "tall", "mixed"]
PD = ["seen", "unseen", "unseencat", "mixed", "vhandle"]


def successes(path: Path) -> int | None:
    for p in (path.with_suffix(".json"), Path(str(path.with_suffix(".json")) + ".gz")):
        if p.is_file():
            opener = gzip.open if p.suffix == ".gz" else open
            with opener(p, "rt") as f:
                return json.load(f)["cell"]["rate"]["successes"]
    return None


def recorded(task: str) -> dict[str, int]:
    """The shipped policies' dev counts on these seeds, measured before this experiment."""
    if task == "OpenDoor":
        return {c: successes(RESULTS / "path-actions" / f"dev_shipped_{c}") if c in ("sink", "tall", "mixed")
                else successes(RESULTS / "families-protocol" / f"dev_base_{c}") for c in OD}
    return {c: successes(RESULTS / "pulldrawer-scaled" / f"dev_scaled_{c}") for c in PD}


def counts(prefix: str, cells: list[str]) -> dict[str, int] | None:
    got = {}
    for c in cells:
        here = successes(DEV / f"dev_{prefix}_{c}")
        got[c] = successes(DEV / f"{prefix}_{c}") if here is None else here
    return None if any(v is None for v in got.values()) else got


def meets(cand: dict[str, int], base: dict[str, int], margin: int = 0, guarded=None) -> bool:
    cells = guarded or list(base)
    return sum(cand.values()) >= sum(base.values()) + margin and all(cand[c] >= base[c] - 2 for c in cells)


base = {"OpenDoor": recorded("OpenDoor"), "PullDrawer": recorded("PullDrawer")}
for t, b in base.items():
    print(f"{t} shipped (recorded): {b} total {sum(b.values())}")
best, best_total, winner_od = None, -1, base["OpenDoor"]
for name in ("pf", "pf2", "pf3"):
    od, pd = counts(f"od_{name}", OD), counts(f"pd_{name}", PD)
    if od is None or pd is None:
        print(f"{name}: not all cells measured")
        continue
    ok = meets(od, base["OpenDoor"]) and meets(pd, base["PullDrawer"])
    total = sum(od.values()) + sum(pd.values())
    print(f"{name}: OpenDoor {od} total {sum(od.values())}; PullDrawer {pd} total {sum(pd.values())}; "
          f"criterion 1 {'met' if ok else 'missed'}")
    if ok and total > best_total:
        best, best_total, winner_od = name, total, od
print(f"WINNER {best or 'none'}")
path = counts("path", OD)
if path is not None:
    print(f"path: {path} total {sum(path.values())} against {sum(winner_od.values())}")
    print("PATH ADOPT" if meets(path, winner_od, 5, ["seen", "unseen", "unseencat"]) else "PATH KEEP")
