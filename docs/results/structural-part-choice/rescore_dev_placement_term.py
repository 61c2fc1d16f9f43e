"""Re-score logged dev candidates with an extra task-placement term (dev only).

    python rescore_dev_placement_term.py main_PullDrawer.json main_OpenDoor.json robust_PullDrawer.json robust_OpenDoor.json
(uncompressed dev3_/dev2_ files of this folder)."""
import os, sys, numpy as np
paths = sys.argv[1:]
exec(open(os.path.join(os.path.dirname(os.path.abspath(__file__)), "rescore_dev.py")).read().split('if __name__ == "__main__":')[0])
import afford_studio.affordance.structure as S2
cases = load(paths)
def choose_front(case, w, wf, wfr, margin=0.05):
    cs = case["cs"]; descs = [t for _, t, _ in cs]
    allowed = [i for i, d in enumerate(descs) if S.is_part(d)] or list(range(len(cs)))
    exact = bool(case["front"]) and S.fronts_match(case["front"], descs)
    mirror = (not exact) and S.has_mirror_twins([descs[i] for i in allowed])
    tot, st = [], []
    for i in allowed:
        sim, _ = S.structure_similarity(descs[i], case["src"], w, mirror=mirror)
        fr = np.exp(-0.5 * (descs[i].world[1] / 0.08) ** 2)
        tot.append(sim + wf * cs[i][0] + wfr * fr); st.append(sim)
    best = int(np.argmax(tot))
    if mirror:
        top = max(st); ties = [j for j in range(len(allowed)) if st[j] >= top - margin]
        if len({descs[allowed[j]].slot for j in ties}) > 1:
            best = min(ties, key=lambda j: abs(descs[allowed[j]].world[1]))
    return cs[allowed[best]][2]
S.HEIGHT_SCALE = 0.15
for wfr in (0, 0.05, 0.1, 0.2, 0.3, 0.5):
    out = {}
    for c in cases:
        ok = choose_front(c, dict(S.STRUCTURE_WEIGHTS), 0.25, wfr)
        a = out.setdefault((c["task"], c["memory"], c["placement"] if c["memory"] != "main" else c["split"]), [0, 0]); a[0] += (not ok); a[1] += 1
    print(wfr, sum(v[0] for v in out.values()), {k: v for k, v in out.items() if v[0]})
