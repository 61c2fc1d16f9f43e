"""Traced episodes: the handle's contact point (carried by the door's measured opening about the true hinge)
in the TCP frame over the held phase: x, y, z (z = approach, pointing into the gripper), and finger width."""
import gzip, json, sys, numpy as np
from afford_studio.robot.panda import thread_panda
from afford_studio.robot.posture import hinge_circle, rotation_motion
P = thread_panda()
d = json.load(gzip.open(sys.argv[1]) if sys.argv[1].endswith(".gz") else open(sys.argv[1]))
only = set(sys.argv[2:])
for e in d['episodes']:
    if only and str(e['spec']['instance']) + ":" + str(e['spec']['seed']) not in only and str(e['spec']['instance']) not in only:
        continue
    g = np.array(e['grasped_flags']); J = np.array(e['joints']); op = np.array(e['opening'])
    if not g.any():
        continue
    c = np.array(e['gt_contact']); centre, ax = hinge_circle(c, np.array(e['gt_trajectory']))
    first = int(np.argmax(g))
    print(e['spec']['category'], e['spec']['instance'], e['spec']['seed'], 'success', e['success'])
    for t in range(first - 5, len(g), 8):
        M = rotation_motion(centre, ax, op[t]); h = M[:3, :3] @ c + M[:3, 3]
        T = P.fk(J[t][:9]); loc = T[:3, :3].T @ (h - T[:3, 3])
        print(f"  t {t:3d} door {op[t]:.2f} held {int(g[t])} handle-in-tcp x {100*loc[0]:+5.1f} y {100*loc[1]:+5.1f} z {100*loc[2]:+5.1f} cm width {1000*(J[t][7]+J[t][8]):4.1f} mm")
