"""Offline: at each traced episode's grasp, would a grasp pitched about the hinge-axis direction follow the
transferred arc better than the policy's own? (reach fraction, joint margin) per pitch offset."""
import json, gzip, sys
import numpy as np
from afford_studio.robot.panda import thread_panda
from afford_studio.robot.posture import arc_motions, follow
from afford_studio.affordance.motion import motion_kind

def rot(axis, a):
    axis = axis / np.linalg.norm(axis); K = np.array([[0,-axis[2],axis[1]],[axis[2],0,-axis[0]],[-axis[1],axis[0],0]])
    return np.eye(3) + np.sin(a)*K + (1-np.cos(a))*K@K

P = thread_panda()
d = json.load(gzip.open(sys.argv[1]) if sys.argv[1].endswith('.gz') else open(sys.argv[1]))
for e in d['episodes']:
    c = np.array(e['contact']); tau = np.array(e['trajectory'])
    J = np.array(e['joints']); tcp = np.array(J)  # (T+1, 9)
    op = np.array(e['opening'])
    gf = np.array(e['grasped_flags'])
    # the grasp: first step the fingers are closed within 3 cm of the contact
    k = None
    for t in range(len(J)):
        T = P.fk(J[t]); w = J[t][7] + J[t][8]
        if np.linalg.norm(T[:3, 3] - c) < 0.03 and w < 0.05:
            k = t; break
    if k is None:
        print(e['spec']['instance'], e['spec']['seed'], 'never near with closed fingers'); continue
    Tg = P.fk(J[k])
    M = arc_motions(c, tau)
    Pts = np.vstack([c, tau]); n = np.linalg.svd(Pts - Pts.mean(0))[2][2]
    row = []
    for deg in range(-50, 51, 10):
        T = Tg.copy(); T[:3, :3] = rot(n, np.deg2rad(deg)) @ Tg[:3, :3]
        q0 = P.ik(T, J[k], restarts=0, max_iters=100).q
        r, m = follow(P, q0, T, M)
        row.append(f"{deg:+d}:{r:.2f}/{m:.2f}")
    lost = int(np.argmax(~gf[k:])) + k if (~gf[k:]).any() else None
    print(e['spec']['instance'], e['spec']['seed'], 'ok' if e['success'] else 'FAIL', 'grasp@', k, 'max', round(e['max_opening'], 2),
          'lost@', lost, 'op@lost', None if lost is None else round(op[lost], 2), '| n', np.round(n, 2))
    print('   ', ' '.join(row))
    # actual joints' margin along the episode after the grasp
    from afford_studio.robot.posture import joint_margin
    mm = [joint_margin(P, J[t]) for t in range(k, len(J))]
    lim = [[j for j in range(7) if J[t][j] <= P.lower[j] + 0.02 or J[t][j] >= P.upper[j] - 0.02] for t in range(k, len(J), 10)]
    print('    margin min', round(min(mm), 3), 'joints near limit every 10 steps:', lim[:12])
