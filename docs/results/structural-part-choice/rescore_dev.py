"""Offline re-scoring of the structural part choice on logged dev candidates (dev only): re-computes every
candidate's structural score from the descriptions a transfer-bench run logged, for a grid of cue weights.

    python rescore_dev.py dev3_main_PullDrawer.json dev3_main_OpenDoor.json dev2_robust_PullDrawer.json
(uncompressed files of this folder); rescore_dev.out is the run that chose the weights."""
import json, sys, itertools
from types import SimpleNamespace as NS
import numpy as np
import afford_studio.affordance.structure as S

def D(d):
    return NS(kind=d["kind"], hinge=d["hinge"], orientation=d.get("orientation", ""), pos=np.array(d["pos"]),
              size=np.array(d["size"]), height=d.get("height", 0.0), asym=np.array(d.get("asym", [0, 0])),
              world=np.array(d["world"]), hinge_side=d.get("hinge_side", ""), slot=S.FrontSlot(**d["slot"]) if d.get("slot") else None)

REACH = 0.45
def reach_ranks(descs):
    out = [0] * len(descs)
    for kind in {d.kind for d in descs}:
        idx = [i for i, d in enumerate(descs) if d.kind == kind and S.is_part(d)]
        idx.sort(key=lambda i: abs(descs[i].height - REACH))
        r, prev = -1, None
        for i in idx:
            v = abs(descs[i].height - REACH)
            if prev is None or v - prev > 0.03: r += 1
            prev = v
            out[i] = r
    return out

def load(paths, pipeline="default"):
    cases = []
    for p in paths:
        r = json.load(open(p))
        for row in r["per_scene"]:
            if row.get("pipeline", "default") != pipeline: continue
            pc = row.get("part_choice") or {}
            if not row.get("candidates") or pc.get("source_description") is None: continue
            cs = [(c["terms"]["feature"], D(c["description"]), c["right_part"]) for c in row["candidates"]]
            tr = reach_ranks([t for _, t, _ in cs])
            for (f, t, ok), k in zip(cs, tr): t.reach_rank = k
            front = [D(x) for x in pc.get("source_front", [])]
            src = D(pc["source_description"])
            fr = reach_ranks(front)
            src.reach_rank = 0
            for d, k in zip(front, fr):
                if np.allclose(d.world, src.world): src.reach_rank = k
            cases.append(dict(split=row.get("split"), memory=row.get("memory", "main"), placement=row.get("placement", "easy"),
                              src=src, front=front, cs=cs, obj=row["object"], task=r["task"]))
    return cases

def choose(case, w, wf, margin=0.05, tie="front"):
    cs = case["cs"]
    descs = [t for _, t, _ in cs]
    allowed = [i for i, d in enumerate(descs) if S.is_part(d)] or list(range(len(cs)))
    exact = bool(case["front"]) and S.fronts_match(case["front"], descs)
    mirror = (not exact) and S.has_mirror_twins([descs[i] for i in allowed])
    tot, st = [], []
    for i in allowed:
        sim, dd = S.structure_similarity(descs[i], case["src"], w, mirror=mirror)
        tot.append(sim + wf * cs[i][0]); st.append(sim)
    best = int(np.argmax(tot))
    if mirror and tie == "front":
        top = max(st)
        ties = [j for j in range(len(allowed)) if st[j] >= top - margin]
        if len({descs[allowed[j]].slot for j in ties}) > 1:
            best = min(ties, key=lambda j: abs(descs[allowed[j]].world[1]))
    return cs[allowed[best]][2]

def evaluate(cases, w, wf, hs, margin=0.05, tie="front"):
    S.HEIGHT_SCALE = hs
    out = {}
    for c in cases:
        ok = choose(c, w, wf, margin, tie)
        a = out.setdefault((c["task"], c["split"], c["memory"], c["placement"]), [0, 0]); a[0] += (not ok); a[1] += 1
    return out

if __name__ == "__main__":
    cases = load(sys.argv[1:])
    print(len(cases), "cases")
    base = dict(S.STRUCTURE_WEIGHTS)
    cur = evaluate(cases, base, 0.25, 0.15)
    print("current", sum(v[0] for v in cur.values()), {k: v for k, v in cur.items() if v[0]})
    res = []
    for wf, hs, wh, wr, wc, wp, wsz, wre in itertools.product([0.25], [0.15], [0.5, 1, 2], [0.5, 1], [1], [0.5, 1], [1], [0, 1, 2, 3]):
        w = {**base, "height": wh, "row": wr, "col": wc, "pos": wp, "size": wsz, "reach": wre}
        out = evaluate(cases, w, wf, hs)
        res.append((sum(v[0] for v in out.values()), (wf, hs, wh, wr, wc, wp, wsz, wre), out))
    res.sort(key=lambda x: x[0])
    print("(wf, hs, height, row, col, pos, size, reach)")
    for r in res[:12]:
        print(r[0], r[1], {k: v for k, v in r[2].items() if v[0]})
    # how many settings tie at the best
    print("settings at best:", sum(1 for r in res if r[0] == res[0][0]), "of", len(res))
