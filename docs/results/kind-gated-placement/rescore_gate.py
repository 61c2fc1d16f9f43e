"""Dev only: re-score logged part-choice candidates with the placement prior gated by the task's part kind,
and with other size tolerances of the exact-front test (``structure.SAME_FRONT_SIZE_TOL``).

    python rescore_gate.py FILE.json ...   (uncompressed dev logs: ../structural-part-choice/dev3_main_*,
    dev2_robust_PullDrawer, dev3_robust_OpenDoor, ../placement-prior-and-handle-roll/dev_before_families_*)
Every case is ranked by ``structure.rank_candidates`` itself (the code the pipeline runs), once per gate."""
import json, os, sys
import numpy as np
import afford_studio.affordance.structure as S

here = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "structural-part-choice")
ns: dict = {}
exec(open(os.path.join(here, "rescore_dev.py")).read().split('if __name__ == "__main__":')[0], ns)


TASK_KIND = {"OpenDoor": "door", "PullDrawer": "drawer"}


_SAME_PART = S._same_part


def _same_layout_part(a, b, tol=None):
    """A size-free part match: kind, slot and (doors, ``tol`` "layout") hinge side; ``tol`` "slots": kind and
    slot alone."""
    if a.slot is None or b.slot is None or a.kind != b.kind:
        return False
    if (a.slot.row_top, a.slot.col_left, a.slot.n_rows, a.slot.n_cols) != (b.slot.row_top, b.slot.col_left,
                                                                           b.slot.n_rows, b.slot.n_cols):
        return False
    return tol == "slots" or a.kind != "door" or S.hinge_of(a) == S.hinge_of(b)


def wrong(case, gate, w_placement=S.PLACEMENT_WEIGHT, lo=S.DOOR_PRIOR_MIN_DOORNESS, tol=S.SAME_FRONT_SIZE_TOL):
    S._same_part = _same_layout_part if tol in ("layout", "slots") else _SAME_PART
    S._same_part.__defaults__ = (tol,)  # the exact-front test's size tolerance
    cs = case["cs"]
    descs = [t for _, t, _ in cs]
    allowed = [i for i, d in enumerate(descs) if S.is_part(d)] or list(range(len(cs)))
    rk = S.rank_candidates([descs[i] for i in allowed], [cs[i][0] for i in allowed],
                           [float(descs[i].world[1]) for i in allowed], case["src"], case["front"],
                           w_placement=w_placement, front=descs,
                           task_kind=TASK_KIND[case["task"]] if gate == "task" else None, door_min_doorness=lo)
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
    runs = [("no prior", dict(gate="all", w_placement=0.0)), ("prior, every candidate", dict(gate="all"))]
    runs += [(f"prior, door task gated at doorness {lo}", dict(gate="task", lo=lo)) for lo in (0.01, 0.25, 0.5, 0.75)]
    runs += [(f"door task gated, exact-front size tolerance {t}", dict(gate="task", tol=t)) for t in (0.15, 0.2, 0.25, 0.3, "layout", "slots")]
    for label, kw in runs:
        out: dict = {}
        for c in cases:
            key = (c["task"], c["memory"], c["placement"] if c["memory"] != "main" else c["split"])
            a = out.setdefault(key, [0, 0])
            a[0] += wrong(c, **kw)
            a[1] += 1
        print(f"{label:40s}", sum(v[0] for v in out.values()), "/", sum(v[1] for v in out.values()),
              {k: v for k, v in out.items() if v[0]})
