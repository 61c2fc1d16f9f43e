import sys, os, json, numpy as np
sys.path.insert(0, os.getcwd())
from afford_studio.eval.runner import find_entry, transfer_pipeline
from afford_studio.eval.episode import EpisodeSpec
from afford_studio.sim.scene import SimConfig
from afford_studio.sim.tasks import TaskEnv
from afford_studio.assets.families import family_instances
from afford_studio.affordance.parts import description_extents, panel_extents
from afford_studio.affordance.geometry import image_gradient
sset, idx = sys.argv[1], [int(x) for x in sys.argv[2:]]
pipe = transfer_pipeline("workspace/memory")
ents = family_instances("OpenDoor", "sink_cabinet", sset, max(idx) + 1)
from afford_studio.seeds import EVAL_SET_SEEDS
for i in idx:
    e = ents[i]
    sp = EpisodeSpec(task="OpenDoor", category=e.category, instance=int(e.seed), split="family", level="easy",
                     seed=EVAL_SET_SEEDS[sset] + i, part=e.part, affordance="transfer", episode=i)
    env = TaskEnv("OpenDoor", find_entry(sp), level="easy", seed=sp.seed, sim_config=SimConfig(), n_points=1024)
    env.reset(seed=sp.seed)
    first = env.capture()
    res = pipe.transfer(first, "OpenDoor")
    tp_info = res.info.get("target_part", {})
    hs = res._target_handles
    a = None
    print(e.seed, "part", e.part, "n handles", len(hs), "articulation", res.info.get("articulation"))
    print("   transfer walk stops", tp_info.get("stops"))
    gt = env.gt_trajectory(); print("   gt hinge side: contact", np.round(env.gt_contact(), 3), "gt end", np.round(gt[-1], 3))
    for h in hs:
        print("   handle", np.round(h.face_center, 3), "axis", np.round(h.axis, 2), "len %.3f" % h.length)
    env.close()
