"""Offline: from a traced policy episode's grasp, do other IK branches of the same grasp pose follow the arc?"""
import gzip, json, sys, numpy as np
from afford_studio.robot.panda import thread_panda
from afford_studio.robot.posture import arc_motions, follow, rotation_about, hinge_axis
panda = thread_panda()
lo, hi = panda.lower[:7], panda.upper[:7]
f = sys.argv[1]
d = json.load(gzip.open(f) if f.endswith(".gz") else open(f))
rng = np.random.default_rng(0)
for e in d['episodes']:
    g = np.array(e['grasped_flags']); J = np.array(e['joints'])
    if not g.any(): continue
    first = int(np.argmax(g)); qg = J[first][:9].copy()
    Tg = panda.fk(qg)
    c = np.array(e['contact']); tau = np.array(e['trajectory'])
    M = arc_motions(c, tau)
    n = hinge_axis(tau, c)
    # extend to 60 deg: repeat motions scaled? use tau as is (45 deg)
    base = follow(panda, qg, Tg, M)
    sols = []
    for s in range(48):
        q0 = qg.copy(); q0[:7] = rng.uniform(lo, hi)
        r = panda.ik(Tg, q0, restarts=0, max_iters=200)
        if r.pos_err > 3e-3 or r.rot_err > 0.02: continue
        if any(np.abs(r.q[:7]-o[:7]).max() < 0.1 for o in sols): continue
        sols.append(r.q.copy())
    res = [(follow(panda, q, Tg, M), np.round(q[:7],1)) for q in sols]
    ok = [x for x in res if x[0][0] >= 1.0]
    print(e['spec']['category'], e['spec']['instance'], 'success', e['success'], 'policy branch follows', np.round(base,2),
          f'| {len(sols)} branches, {len(ok)} follow the whole arc')
    for (rm, q) in sorted(res, key=lambda x: -x[0][0])[:3]:
        print('    ', np.round(rm,2), q)
