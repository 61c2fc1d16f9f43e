"""Traced eval reports (eval --trace): how far the gripper has turned about the world's vertical since the
grasp, against how far the door has opened, when the grasp is lost; and the slope of one against the other."""

import gzip
import json
import sys
import numpy as np
from afford_studio.robot.state import tcp_actions, rot_from_6d


def load(f):
    return json.load(gzip.open(f, 'rt') if str(f).endswith('.gz') else open(f))


def yaw_rel(R, R0):
    Rr = R @ R0.T
    return np.arctan2(Rr[:, 1, 0], Rr[:, 0, 0])

for f in sys.argv[1:]:
    print(f)
    for e in load(f)['episodes']:
        g = np.array(e['grasped_flags'], bool); op = np.array(e['opening'])
        if not g.any():
            continue
        i0 = int(np.argmax(g)); lost = [i for i in range(i0, len(g)) if not g[i]]; i1 = lost[0] if lost else len(g) - 1
        A = tcp_actions(np.array(e['joints'])); R = rot_from_6d(A[:, 3:9])
        T = tcp_actions(np.array(e['targets'])); RT = rot_from_6d(T[:, 3:9])
        y = yaw_rel(R, R[i0]); yt = yaw_rel(RT, R[i0])
        w = A[:, 9]; wt = T[:, 9]
        k = max(i1 - 1, i0)
        # door angle change vs gripper yaw change, at the step before the grasp is lost
        print(f"  {e['spec']['instance']} succ {int(e['success'])} lost@{i1} open {op[k]-op[i0]:+.3f} | tcp yaw {y[k]:+.3f} "
              f"target yaw {yt[min(k, len(yt)-1)]:+.3f} | width {w[k]:.3f} target width {wt[min(k, len(wt)-1)]:.3f} | "
              f"tcp z drift {A[k,2]-A[i0,2]:+.3f}")

print("slope |tcp yaw| / opening over the grasped steps with opening > 0.05 rad")
for f in sys.argv[1:]:
    out = []
    for e in load(f)['episodes']:
        g = np.array(e['grasped_flags'], bool); op = np.array(e['opening'])
        if not g.any():
            continue
        i0 = int(np.argmax(g)); lost = [i for i in range(i0, len(g)) if not g[i]]; i1 = lost[0] if lost else len(g)
        A = tcp_actions(np.array(e['joints'])); R = rot_from_6d(A[:, 3:9]); y = np.abs(yaw_rel(R, R[i0]))
        s = slice(i0, i1); o = op[s] - op[i0]; m = o > 0.05
        if m.sum() < 3:
            out.append(f"{e['spec']['instance']}:-"); continue
        out.append(f"{e['spec']['instance']}:{np.polyfit(o[m], y[s][m], 1)[0]:.2f}{'*' if e['success'] else ''}")
    print(" ", f.split('/')[-1], " ".join(out))
