"""Dev check (python upright_check.py BENCH_CACHE): how often does the transfer's detected handle bar read upright (the handle roll would fire) on
PullDrawer dev scenes of the training categories and of the vertical-handle family?"""
import sys, glob, os, numpy as np
from afford_studio.affordance.memory import AffordanceMemory
from afford_studio.affordance.pipeline import TransferPipeline
from afford_studio.perception.rgbd import load_scene
from afford_studio.policy.layout import HANDLE_ROLL_MIN
mem = AffordanceMemory("workspace/memory", create=False)
pipe = TransferPipeline(mem)
keys = sorted(glob.glob(os.path.join(sys.argv[1], "v2-PullDrawer-easy-*")))
sel = [k for k in keys if k.rsplit("-", 1)[1][:3] in ("170", "171", "172", "173", "320", "321")]
up = {}
for k in sel:
    sc = load_scene(os.path.join(k, "scene"))
    try:
        r = pipe.transfer(sc, "PullDrawer")
    except Exception as e:
        print("ERR", k, e); continue
    ax = r.handle_axis()
    x = r.tau[1] - r.tau[0]; x = x / np.linalg.norm(x)
    upright = None
    if ax is not None:
        u = np.array([0, 0, 1.0]) - x[2] * x
        h = ax - (ax @ x) * x
        upright = abs(h @ u) / (np.linalg.norm(h) * np.linalg.norm(u) + 1e-9) > np.cos(HANDLE_ROLL_MIN)
    cat = os.path.basename(k).split("-")[3]
    a = up.setdefault(cat, [0, 0, 0]); a[0] += bool(upright); a[1] += ax is None; a[2] += 1
    print(os.path.basename(k), "upright" if upright else ("NO AXIS" if ax is None else "level"), flush=True)
print({c: dict(upright=v[0], no_axis=v[1], n=v[2]) for c, v in up.items()})
