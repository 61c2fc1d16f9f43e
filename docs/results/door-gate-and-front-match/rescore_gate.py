"""Dev only: re-score every logged dev part-choice candidate under the rule variants this folder decided
between, with ``structure.rank_candidates`` itself (the code the pipeline runs) and local versions of the two
helpers that changed, so the earlier rules can be re-run too:

- the placement prior for every candidate, or for door tasks gated at a doorness threshold;
- the exact-front test by panel size (log ratio under a tolerance; 0.12, the rule before and after), by
  layout (kind, slot, hinge side) or by slots (kind and slot; tried, then dropped after the test run);
- the slot distance between fronts of different counts: the nearer of both ends (earlier) or the end the
  source's part is nearer (shipped).

    python rescore_gate.py FILE.json ...   (uncompressed dev logs: ../structural-part-choice/dev3_main_*,
    dev2_robust_PullDrawer, dev3_robust_OpenDoor, ../placement-prior-and-handle-roll/dev_before_families_*)
rescore_gate.out is the run that made the choices."""
import json, os, sys

import numpy as np

import afford_studio.affordance.structure as S

here = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "structural-part-choice")
ns: dict = {}
exec(open(os.path.join(here, "rescore_dev.py")).read().split('if __name__ == "__main__":')[0], ns)
TASK_KIND = {"OpenDoor": "door", "PullDrawer": "drawer"}


def same_part(rule):
    def same(a, b):
        if a.slot is None or b.slot is None or a.kind != b.kind:
            return False
        if (a.slot.row_top, a.slot.col_left, a.slot.n_rows, a.slot.n_cols) != (b.slot.row_top, b.slot.col_left,
                                                                               b.slot.n_rows, b.slot.n_cols):
            return False
        if rule == "slots":
            return True
        if rule == "layout":
            return a.kind != "door" or S.hinge_of(a) == S.hinge_of(b)
        return bool(np.all(np.abs(np.log(np.maximum(a.size, 1e-3) / np.maximum(b.size, 1e-3))) < rule))
    return same


def slot_distance(rule):
    def dist(a_first, a_last, b_first, b_last, n_a, n_b):
        if n_a == n_b:
            return float(min(abs(a_first - b_first), 1))
        if rule == "source" and b_first != b_last:
            return float(min(abs(a_first - b_first) if b_first < b_last else abs(a_last - b_last), 1))
        return float(min(abs(a_first - b_first), abs(a_last - b_last), 1))
    return dist


def wrong(case, gate=0.0, front=0.12, slots="either", w_placement=S.PLACEMENT_WEIGHT):
    S._same_part, S._slot_distance = same_part(front), slot_distance(slots)
    cs = case["cs"]
    descs = [t for _, t, _ in cs]
    allowed = [i for i, d in enumerate(descs) if S.is_part(d)] or list(range(len(cs)))
    rk = S.rank_candidates([descs[i] for i in allowed], [cs[i][0] for i in allowed],
                           [float(descs[i].world[1]) for i in allowed], case["src"], case["front"],
                           w_placement=w_placement, front=descs, task_kind=TASK_KIND[case["task"]],
                           door_min_doorness=gate)
    return not cs[allowed[rk.best]][2]


if __name__ == "__main__":
    cases = []
    for f in sys.argv[1:]:
        cs = ns["load"]([f])
        data = json.load(open(f))
        if "families" in data:  # tag the family into "memory"
            rows = [r for r in data["per_scene"] if r.get("pipeline", "default") == "default" and r.get("candidates")
                    and (r.get("part_choice") or {}).get("source_description")]
            for c, r in zip(cs, rows):
                c["memory"] = "fam:" + r["family"]
        cases += cs
    print(len(cases), "cases")
    runs = [("no prior (earlier rules)", dict(w_placement=0.0)), ("prior, every candidate (earlier rule)", {})]
    runs += [(f"door tasks gated at doorness {g}", dict(gate=g)) for g in (0.01, 0.25, 0.5, 0.75)]
    runs += [(f"gate 0.25, front match by size, tolerance {t}", dict(gate=0.25, front=t)) for t in (0.15, 0.2, 0.3)]
    runs += [("gate 0.25, front match by layout (hinges)", dict(gate=0.25, front="layout")),
             ("gate 0.25, front match by slots", dict(gate=0.25, front="slots")),
             ("gate 0.25, slots, slot distance from the source's end", dict(gate=0.25, front="slots",
                                                                                   slots="source")),
             ("no gate, front by size 0.12, slot distance from the source's end", dict(slots="source"))]
    for label, kw in runs:
        out: dict = {}
        for c in cases:
            key = (c["task"], c["memory"], c["placement"] if c["memory"] != "main" else c["split"])
            a = out.setdefault(key, [0, 0])
            a[0] += wrong(c, **kw)
            a[1] += 1
        print(f"{label:76s}", sum(v[0] for v in out.values()), "/", sum(v[1] for v in out.values()),
              {k: v for k, v in out.items() if v[0]})
