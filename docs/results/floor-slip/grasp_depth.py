"""Traced episodes: where the true contact sits in the TCP frame 5 steps after the fingers first hold the
handle (z = along the approach, positive = ahead of the TCP), and the finger width then.
Usage: python grasp_depth.py TRACE.json [...] (eval ... --trace output)."""
import gzip, json, sys, numpy as np
from afford_studio.robot.panda import thread_panda
from afford_studio.robot.posture import hinge_circle, rotation_motion
P = thread_panda()
for f in sys.argv[1:]:
    d = json.load(gzip.open(f) if f.endswith(".gz") else open(f))
    for e in d['episodes']:
        g = np.array(e['grasped_flags']); J = np.array(e['joints']); op = np.array(e['opening'])
        if not g.any():
            print(e['spec']['category'], e['spec']['instance'], 'never grasped'); continue
        c = np.array(e['gt_contact']); centre, ax = hinge_circle(c, np.array(e['gt_trajectory']))
        first = int(np.argmax(g)); t = first + 5
        M = rotation_motion(centre, ax, op[t]); h = M[:3, :3] @ c + M[:3, 3]
        T = P.fk(J[t][:9]); loc = T[:3, :3].T @ (h - T[:3, 3])
        print(f"{e['spec']['category']:20s} {e['spec']['instance']} {'ok  ' if e['success'] else 'FAIL'} max {e['max_opening']:.2f} contact-in-tcp z {100*loc[2]:+.1f} y {100*loc[1]:+.1f} x {100*loc[0]:+.1f} cm width {1000*(J[t][7]+J[t][8]):.1f}")
