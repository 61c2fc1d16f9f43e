"""Dev traces: one episode step by step (every 4th control step from the grasp): opening, gripper yaw minus
door turn, target yaw minus actual, finger width, TCP speed and the target lead.  Usage: FILE INSTANCE"""
import gzip, json, sys, numpy as np

def load(f):
    return json.load(gzip.open(f, 'rt') if str(f).endswith('.gz') else open(f))

from afford_studio.robot.state import tcp_actions, rot_from_6d
f, inst = sys.argv[1], int(sys.argv[2])
d = load(f)
for e in d['episodes']:
    if e['spec']['instance'] != inst: continue
    g = np.array(e['grasped_flags'], bool); op = np.array(e['opening'])
    A = tcp_actions(np.array(e['joints'])); AT = tcp_actions(np.array(e['targets']))
    R = rot_from_6d(A[:, 3:9]); RT = rot_from_6d(AT[:, 3:9])
    h = np.unwrap(np.arctan2(R[:, 1, 2], R[:, 0, 2])); ht = np.unwrap(np.arctan2(RT[:, 1, 2], RT[:, 0, 2]))
    i0 = int(np.argmax(g))
    gt = np.array(e['gt_trajectory'])
    for i in range(i0 - 2, min(len(g), i0 + 80), 4):
        v = A[min(i + 1, len(A) - 1), :3] - A[i, :3]
        print(f"{i:4d} g{int(g[i])} open {op[i]:.3f} yaw-door {np.degrees(h[i]-h[i0]-(op[i]-op[i0])*np.sign(h[-1]-h[i0] or 1)):+6.1f} "
              f"tgt-yaw {np.degrees(ht[min(i,len(ht)-1)]-h[i]):+6.1f} width {A[i,9]:.3f} speed {np.linalg.norm(v)*25*100:5.1f} cm/s "
              f"lead {np.linalg.norm(AT[min(i,len(AT)-1),:3]-A[i,:3])*100:4.1f} cm")
