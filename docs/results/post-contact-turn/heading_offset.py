"""Dev traces (eval --trace): the gripper approach heading minus (tau tangent + pi), in degrees, at the grasp,
half-way and the step before the grasp is lost: a constant offset means the gripper turns with the path."""
import gzip, json, sys, numpy as np

def load(f):
    return json.load(gzip.open(f, 'rt') if str(f).endswith('.gz') else open(f))

from afford_studio.robot.state import tcp_actions, rot_from_6d
from afford_studio.policy.guidance import tangent_heading
for f in sys.argv[1:]:
    d = load(f); print(f.split('/')[-1])
    for e in d['episodes']:
        g = np.array(e['grasped_flags'], bool)
        if not g.any(): continue
        i0 = int(np.argmax(g)); A = tcp_actions(np.array(e['joints'])); R = rot_from_6d(A[:, 3:9])
        psi = np.arctan2(R[:, 1, 2], R[:, 0, 2])
        gt = np.array(e["gt_trajectory"])[None]; tau = np.array(e["trajectory"])[None] if e["trajectory"] is not None else gt
        lost = [i for i in range(i0, len(g)) if not g[i]]; i1 = lost[0] if lost else len(g) - 1
        out = []
        for i in (i0, (i0 + i1) // 2, i1 - 1):
            phi = tangent_heading(A[i:i+1, :3][None], tau)[0, 0]; phig = tangent_heading(A[i:i+1, :3][None], gt)[0, 0]
            w = lambda x: np.degrees(np.arctan2(np.sin(x), np.cos(x)))
            out.append(f"{w(psi[i] - phi - np.pi):+6.1f}/{w(psi[i] - phig - np.pi):+6.1f}")
        print(f"  {e['spec']['instance']} succ {int(e['success'])} psi-(phi+pi) tau/gt at grasp, mid, loss: {'  '.join(out)}")
