"""Traced episodes: the true contact's depth along the approach of the first closing target near it (the
commanded TCP) and of the actual TCP 8 steps later (positive = the contact ahead of the TCP).
Usage: python close_depth.py TRACE.json [...]."""
import gzip, json, sys, numpy as np
from afford_studio.robot.panda import thread_panda
P = thread_panda()
for f in sys.argv[1:]:
    d = json.load(gzip.open(f) if f.endswith(".gz") else open(f))
    for e in d['episodes']:
        gc = np.array(e['gt_contact']); T = np.array(e['targets']); J = np.array(e['joints'])
        w = T[:, 7] + T[:, 8]
        idx = [t for t in range(len(T)) if w[t] < 0.04 and np.linalg.norm(P.fk(T[t][:9])[:3, 3] - gc) < 0.06]
        if not idx:
            print(e['spec']['instance'], 'no close near'); continue
        t = idx[0]; Tc = P.fk(T[t][:9]); Ta = P.fk(J[min(t + 8, len(J) - 1)][:9])
        print(f"{e['spec']['category'][:10]} {e['spec']['instance']} {'ok  ' if e['success'] else 'FAIL'} close cmd@{t}: gt depth along approach {100*(gc-Tc[:3,3])@Tc[:3,2]:+.1f} cm (cmd), {100*(gc-Ta[:3,3])@Ta[:3,2]:+.1f} cm actual 8 steps later; approach z {np.round(Tc[:3,2],2)}")
