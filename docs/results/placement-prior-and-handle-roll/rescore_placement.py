"""Dev only: re-score logged part-choice candidates with a task-placement prior (and, rejected, a reach rule).

    python rescore_placement.py FILE.json ...   (uncompressed dev logs: ../structural-part-choice/dev3_main_*,
    dev2_robust_PullDrawer, dev3_robust_OpenDoor, and this folder's dev_before_families_*)
Modes: "current" (the structural choice as it was), "place" (+ wt x exp(-y^2 / 2 sig^2), mirror ties on the
totals, skipped on exact front matches with skip_exact); rescore_placement.out is the run that chose 0.5 / 0.08."""
import json, sys, os, numpy as np
sys.argv_saved = sys.argv
here = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "structural-part-choice")
exec(open(os.path.join(here, "rescore_dev.py")).read().split('if __name__ == "__main__":')[0])

def lateral(descs):
    """|offset| (m) of each part's handle from the front's middle, from a fit world-y ~ pos-x over the parts."""
    px = np.array([d.pos[0] for d in descs]); wy = np.array([d.world[1] for d in descs])
    if len(descs) < 2 or np.ptp(px) < 0.1:
        return np.zeros(len(descs))
    a, b = np.polyfit(px, wy, 1)
    mid = a * 0.5 + b
    return np.abs(wy - mid)

def choose2(case, w, wf, mode, wt=1.0, tol=0.03, lat=0.3, margin=0.05, sig=0.08, tiemode='structure', skip_exact=False):
    cs = case["cs"]; descs = [t for _, t, _ in cs]
    allowed = [i for i, d in enumerate(descs) if S.is_part(d)] or list(range(len(cs)))
    exact = bool(case["front"]) and S.fronts_match(case["front"], descs)
    mirror = (not exact) and S.has_mirror_twins([descs[i] for i in allowed])
    L = lateral(descs)
    cost = {i: abs(descs[i].height - REACH) + lat * L[i] for i in allowed}
    tot, st = {}, {}
    for i in allowed:
        sim, _ = S.structure_similarity(descs[i], case["src"], w, mirror=mirror)
        st[i] = sim; tot[i] = sim + wf * cs[i][0]
    if mode == "current":
        pass
    elif mode == "place":
        for i in ([] if (exact and skip_exact) else allowed): tot[i] += wt * np.exp(-0.5 * (descs[i].world[1] / sig) ** 2)
    elif mode == "term":   # continuous designation term
        for i in allowed: tot[i] -= wt * cost[i] / 0.1
    elif mode == "lex":    # same kind as the source's best structural match, then the task's most reachable
        kind_ok = [i for i in allowed if descs[i].kind == case["src"].kind] or allowed
        best_cost = min(cost[i] for i in kind_ok)
        near = [i for i in kind_ok if cost[i] <= best_cost + tol]
        b = max(near, key=lambda i: tot[i])
        return cs[b][2]
    b = max(allowed, key=lambda i: tot[i])
    if mirror and tiemode == "none":
        return cs[b][2]
    if mirror:
        ref = st if tiemode == "structure" else tot
        top = max(ref.values()); ties = [j for j in allowed if ref[j] >= top - margin]
        if len({descs[j].slot for j in ties}) > 1:
            b = min(ties, key=lambda j: abs(descs[j].world[1]))
    return cs[b][2]

def run(cases, **kw):
    out = {}
    for c in cases:
        ok = choose2(c, dict(S.STRUCTURE_WEIGHTS), 0.25, **kw)
        key = (c["task"], c["memory"], c.get("family") or c["placement"] if c["memory"] != "main" else c["split"])
        a = out.setdefault(key, [0, 0]); a[0] += (not ok); a[1] += 1
    return out

if __name__ == "__main__":
    files = sys.argv_saved[1:]
    cases = []
    for f in files:
        cs = load([f])
        fam = json.load(open(f))
        # family files: tag the family into "memory"
        if "families" in fam:
            rows = [r for r in fam["per_scene"] if r.get("pipeline", "default") == "default" and r.get("candidates") and (r.get("part_choice") or {}).get("source_description")]
            for c, r in zip(cs, rows): c["memory"] = "fam:" + r["family"]
        cases += cs
    print(len(cases), "cases")
    S.HEIGHT_SCALE = 0.15
    for kw in [dict(mode="current")] + [dict(mode="place", wt=w, sig=sg, tiemode="total", skip_exact=se) for w in (0.3, 0.5, 0.75) for sg in (0.08, 0.12) for se in (False, True)]:
        out = run(cases, **kw)
        print(kw, sum(v[0] for v in out.values()), "/", sum(v[1] for v in out.values()), {k: v for k, v in out.items() if v[0]})
