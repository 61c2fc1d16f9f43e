"""Traced eval reports (eval --trace): distance of the executed TCP and of the predicted rows to the
transferred trajectory tau while the handle is held, and tau against the ground-truth trajectory."""

import gzip
import json
import sys
import numpy as np


def load(f):
    return json.load(gzip.open(f, 'rt') if str(f).endswith('.gz') else open(f))


def proj(p, poly):
    a = poly[:-1]; ab = poly[1:] - a
    den = (ab * ab).sum(-1); den = np.where(den > 0, den, 1)
    t = np.clip(((p[:, None] - a) * ab).sum(-1) / den, 0, 1)
    q = a + t[..., None] * ab
    d = np.linalg.norm(p[:, None] - q, axis=-1)
    return d.min(-1)

for f in sys.argv[1:]:
    print(f)
    for e in load(f)['episodes']:
        tau = np.array(e['trajectory']); gt = np.array(e['gt_trajectory']) if e.get('gt_trajectory') else None
        tcp = np.array(e['tcp']); g = np.array(e['grasped_flags'], bool); op = np.array(e['opening'])
        tg = "" if gt is None else f"tau-gt max {np.abs(proj(tau, gt)).max():.3f} end {np.linalg.norm(tau[-1]-gt[-1]):.3f}"
        if not g.any():
            print(f"  {e['spec']['instance']} never grasped {tg}"); continue
        i0 = int(np.argmax(g)); lost = [i for i in range(i0, len(g)) if not g[i]]
        i1 = lost[0] if lost else len(g)
        dh = proj(tcp[i0:i1], tau)
        pred = []
        for c in e['chunks']:
            if i0 <= c['step'] < i1 and c.get('tcp_full'):
                pred.append(proj(np.array(c['tcp_full']), tau).mean())
        print(f"  {e['spec']['instance']} succ {int(e['success'])} grasp {i0}-{i1} open@lost {op[min(i1, len(op)-1)]:.3f} "
              f"max {op.max():.3f} | exec tcp->tau mean {dh.mean():.3f} max {dh.max():.3f} | pred rows->tau mean "
              f"{np.mean(pred) if pred else float('nan'):.3f} | {tg}")
