"""Dev traces: per episode the grasp and loss steps, the opening reached, the largest target-to-actual TCP
distance, how far the TCP stays from the ground-truth handle path, and the smallest arm-joint margin."""
import gzip, json, sys, numpy as np

def load(f):
    return json.load(gzip.open(f, 'rt') if str(f).endswith('.gz') else open(f))

from afford_studio.robot.state import tcp_actions
from afford_studio.robot.panda import thread_panda
d = load(sys.argv[1])
P = thread_panda()
lo, hi = None, None
try:
    lo, hi = np.array(P.model.lowerPositionLimit)[:7], np.array(P.model.upperPositionLimit)[:7]
except Exception as e:
    print("limits?", e)
for e in d['episodes']:
    g = np.array(e['grasped_flags'], bool)
    if not g.any(): continue
    i0 = int(np.argmax(g)); lost = [i for i in range(i0, len(g)) if not g[i]]; i1 = lost[0] if lost else len(g) - 1
    J = np.array(e['joints']); T = np.array(e['targets'])
    A = tcp_actions(J); AT = tcp_actions(T)
    k = max(i1 - 1, i0)
    track = np.linalg.norm(A[i0:k+1, :3] - AT[i0:k+1, :3], axis=1)
    gt = np.array(e['gt_trajectory']); tau = np.array(e['trajectory'])
    def dpoly(p, poly):
        best = 1e9
        for a, b in zip(poly[:-1], poly[1:]):
            ab = b - a; t = np.clip(np.dot(p - a, ab) / max(np.dot(ab, ab), 1e-12), 0, 1); best = min(best, np.linalg.norm(p - a - t * ab))
        return best
    dg = [dpoly(A[i, :3], gt) for i in range(i0, k + 1)]
    marg = None
    if lo is not None:
        q = J[k, :7]; marg = np.minimum(q - lo, hi - q)
    print(e['spec']['instance'], 'succ', int(e['success']), 'grasp', i0, 'lost', i1, 'open %.2f' % (e['opening'][k] - e['opening'][i0]),
          'track max %.3f' % track.max(), 'tcp-gt mean %.3f max %.3f' % (np.mean(dg), np.max(dg)),
          'joint margin min %.3f (j%d)' % (marg.min(), marg.argmin() + 1) if marg is not None else '')
