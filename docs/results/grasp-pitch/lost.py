import json, sys, numpy as np
from afford_studio.robot.panda import thread_panda
from afford_studio.robot.posture import arc_motions, joint_margin
P = thread_panda()
d = json.load(open(sys.argv[1]))
for e in d['episodes']:
    gf = np.array(e['grasped_flags']); op = np.array(e['opening']); J = np.array(e['joints'])
    c = np.array(e['contact']); tau = np.array(e['trajectory'])
    M = arc_motions(c, tau); ang = [np.degrees(np.arccos(np.clip((np.trace(m[:3,:3])-1)/2,-1,1))) for m in M]
    first = int(np.argmax(gf)) if gf.any() else None
    lost = None
    if first is not None and (~gf[first:]).any(): lost = first + int(np.argmax(~gf[first:]))
    s = f"{e['spec']['instance']} {e['spec']['seed']} {'ok  ' if e['success'] else 'FAIL'} tau {ang[-1]:.0f}deg grasp@{first} "
    if lost is not None:
        q = J[lost]; lim = [(j+1, round(q[j],2)) for j in range(7) if q[j] <= P.lower[j] + 0.03 or q[j] >= P.upper[j] - 0.03]
        s += f"lost@{lost} op {op[lost]:.2f} limits {lim} tcp-c {np.linalg.norm(P.fk(q)[:3,3]-c):.2f}"
        # commanded vs measured at loss
        tg = np.array(e['targets'])[lost-1]
        s += f" cmdwidth {tg[7]+tg[8]:.3f} meas {q[7]+q[8]:.3f}"
    print(s)
