"""Turn of the gripper about the vertical against the door's opening while the handle is held, from an eval
JSON written with --trace: for each episode, from the first grasped step to the grasp's loss (or the end)."""
import json
import sys

import numpy as np

from afford_studio.robot.panda import Panda

panda = Panda()  # base at the origin: headings are relative, so the base yaw cancels in the differences
for path in sys.argv[1:]:
    d = json.load(open(path))
    for i, e in enumerate(d["episodes"]):
        op, g, q = np.array(e["opening"]), np.array(e["grasped_flags"]), np.array(e["joints"])
        if not g.any():
            print(path.split("/")[-1], i, "never grasped")
            continue
        t0 = int(np.argmax(g))
        lost = [t for t in range(t0 + 1, len(g)) if g[t - 1] and not g[t]]
        t1 = lost[0] if lost else len(g) - 1
        z = [panda.fk_se3(q[t]).rotation[:, 2] for t in (t0, t1)]
        yaw = [np.arctan2(v[1], v[0]) for v in z]
        dpsi = abs((yaw[1] - yaw[0] + np.pi) % (2 * np.pi) - np.pi)
        dphi = abs(op[t1] - op[t0])
        print(path.split("/")[-1], i, "success" if e["success"] else "fail", f"held {t0}-{t1}",
              f"door {dphi:.2f} rad, gripper {dpsi:.2f} rad, ratio {dpsi / max(dphi, 1e-3):.2f}",
              "lost" if lost else "kept")
