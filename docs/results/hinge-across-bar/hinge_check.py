"""Transfer-level hinge check: does the transferred door trajectory turn about the true hinge?

python hinge_check.py OUT.json SET START STOP [groups...]; a group is "fam:NAME" or "split:NAME".
Instances START..STOP-1 of each group's instance list for seed set SET (dev|test); Easy, noise seed
= EVAL_SET_SEEDS[SET] + index. Resumable (one JSON line per scene)."""
import json, sys, os, numpy as np
sys.path.insert(0, os.getcwd())
from afford_studio.eval.runner import find_entry, transfer_pipeline
from afford_studio.eval.episode import EpisodeSpec
from afford_studio.sim.scene import SimConfig
from afford_studio.sim.tasks import TaskEnv
from afford_studio.affordance.dynamic import fit_circle_3d
from afford_studio.seeds import EVAL_SET_SEEDS
out, sset, a, b = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
groups = sys.argv[5:]
done = set()
if os.path.exists(out):
    for l in open(out):
        r = json.loads(l); done.add((r["group"], r["category"], r["instance"]))
pipe = transfer_pipeline("workspace/memory")
def hinge(tau):
    f = fit_circle_3d(np.asarray(tau))
    if f is None: return None
    c, r, ax, res = f
    return c, ax / np.linalg.norm(ax), r
for g in groups:
    kind, name = g.split(":")
    if kind == "fam":
        from afford_studio.assets.families import family_instances
        ents = family_instances("OpenDoor", name, sset, b)
    else:
        from afford_studio.assets.splits import benchmark_instances
        ents = benchmark_instances("OpenDoor", name, sset, b)
    for i, e in enumerate(ents[a:b], start=a):
        if (g, e.category, int(e.seed)) in done: continue
        sp = EpisodeSpec(task="OpenDoor", category=e.category, instance=int(e.seed), split=e.split, level="easy",
                         seed=EVAL_SET_SEEDS[sset] + i, part=e.part, affordance="transfer", episode=i)
        env = TaskEnv("OpenDoor", find_entry(sp), level="easy", seed=sp.seed, sim_config=SimConfig(), n_points=1024)
        try:
            env.reset(seed=sp.seed)
            first = env.capture()
            gt = env.gt_trajectory()
            res = pipe.transfer(first, "OpenDoor")
            ht, hg = hinge(res.tau), hinge(gt)
            row = dict(group=g, category=e.category, instance=int(e.seed), seed=sp.seed,
                       contact_err=float(np.linalg.norm(res.c3d - env.gt_contact())))
            if ht is None or hg is None:
                row.update(axis_ok=False, note="straight")
            else:
                dot = abs(float(ht[1] @ hg[1]))
                # distance of the transferred hinge line from the true one, at the contact's height along the axis
                d = hg[0] - ht[0]; d = d - (d @ hg[1]) * hg[1]
                row.update(axis_ok=dot > 0.9, axis_dot=dot, hinge_off=float(np.linalg.norm(d)),
                           gt_vertical=bool(abs(hg[1][2]) > 0.7), r_true=float(hg[2]), r_tr=float(ht[2]))
            art = res.info.get("articulation", {})
            row["articulation"] = {k: v for k, v in art.items() if isinstance(v, (int, float, str, bool))}
            cand = (res.candidates or [None])[0]
            if cand is not None:
                dsc = cand.description if isinstance(cand.description, dict) else cand.description
                row["desc"] = {k: dsc.get(k) for k in ("size", "asym", "orientation", "hinge", "hinge_side")} if isinstance(dsc, dict) else str(dsc)
        except Exception as ex:
            row = dict(group=g, category=e.category, instance=int(e.seed), error=repr(ex))
        finally:
            env.close()
        with open(out, "a") as f:
            f.write(json.dumps(row, default=float) + "\n")
        print(g, e.category, e.seed, row.get("axis_ok"), round(row.get("hinge_off", -1), 3), row.get("desc", {}).get("size") if isinstance(row.get("desc"), dict) else None, flush=True)
