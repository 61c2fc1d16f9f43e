"""Traced episode: the TCP while held, against the grasp pose carried by the door's actual opening."""
import gzip, json, sys, numpy as np
from scipy.spatial.transform import Rotation
from afford_studio.robot.panda import thread_panda
from afford_studio.robot.posture import arc_motions
panda = thread_panda()
d = json.load(gzip.open(sys.argv[1]) if sys.argv[1].endswith(".gz") else open(sys.argv[1]))
for e in d['episodes']:
    g = np.array(e['grasped_flags']); J = np.array(e['joints']); T = np.array(e['targets']); op = np.array(e['opening'])
    if not g.any(): continue
    first = int(np.argmax(g)); last = len(g) - 1 - int(np.argmax(g[::-1]))
    M = arc_motions(np.array(e['gt_contact']), np.array(e['gt_trajectory']))[-1]
    rv = Rotation.from_matrix(M[:3, :3]).as_rotvec(); ang = np.linalg.norm(rv); n = rv / ang
    centre = np.linalg.lstsq(np.eye(3) - M[:3, :3], M[:3, 3], rcond=None)[0]
    Tg = panda.fk(J[first][:9])
    print(e['spec']['category'], e['spec']['instance'], 'success', e['success'], 'grasp', first, 'lost', last, 'open at loss', round(op[last], 3))
    r0 = Tg[:3, 3] - centre; r0 -= (r0 @ n) * n
    print('   radius %.3f' % np.linalg.norm(r0))
    for t in list(range(first, last + 1, max(1, (last - first) // 8))) + [last]:
        th = op[t] - op[first]
        R = Rotation.from_rotvec(n * th).as_matrix()
        ideal_p = centre + R @ (Tg[:3, 3] - centre); ideal_R = R @ Tg[:3, :3]
        A = panda.fk(J[t][:9]); C = panda.fk(T[t][:9]) if len(T) > t else A
        def errs(X):
            dp = X[:3, 3] - ideal_p
            rad = ideal_p - centre; rad -= (rad @ n) * n; rad /= np.linalg.norm(rad)
            tan = np.cross(n, rad)
            dR = Rotation.from_matrix(X[:3, :3] @ ideal_R.T).as_rotvec()
            return dp @ rad * 100, dp @ tan * 100, dp @ n * 100, np.degrees(dR @ n), np.degrees(np.linalg.norm(dR - (dR @ n) * n))
        a = errs(A); c = errs(C)
        print('   t %3d door %.2f | actual: rad %+5.1f tan %+5.1f ax %+5.1f cm, turn %+5.1f off %4.1f deg | cmd: rad %+5.1f tan %+5.1f cm turn %+5.1f deg | q6 %.2f q4 %.2f'
              % (t, op[t], *a, c[0], c[1], c[3], J[t][5], J[t][3]))
