"""Diagnostic (privileged): the scripted expert's joint-space move to its far pre-grasp (its pitch and arm
branch), then the shipped policy (or CHECKPOINT) from there. python prefix_diag.py OUT.json dish|flap N [CHECKPOINT]"""
import json, sys, numpy as np
from afford_studio.eval.controllers import Chunk, PolicyController, load_checkpoint, guidance_for
from afford_studio.eval.episode import PolicySource, RunOptions
from afford_studio.eval.runner import make_specs, run_episode
from afford_studio.demos.expert import ScriptedExpert

class Prefix:
    def __init__(self, inner):
        self.inner = inner
        for k in ("n_obs", "n_action", "n_points", "uses_affordance", "needs_points", "obs_resolution"):
            setattr(self, k, getattr(inner, k))
        self.label = "expert pre-grasp + " + inner.label
    def reset(self, env, affordance, seed):
        plan = ScriptedExpert().plan(env)
        ph = np.array(plan.phases)
        self.prefix = plan.actions[: int(np.sum(ph == "move"))]
        self.pitch = plan.pitch
        self.t = 0
        self.inner.reset(env, affordance, seed)
    def act(self, history, affordance):
        if self.t < len(self.prefix):
            a = self.prefix[self.t : self.t + self.n_action]
            if len(a) < self.n_action:
                a = np.vstack([a, np.repeat(a[-1:], self.n_action - len(a), 0)])
            self.t += self.n_action
            return Chunk(actions=a, action_full=a.copy())
        return self.inner.act(history, affordance)

if __name__ == "__main__":
    out, cell, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
    ck = sys.argv[4] if len(sys.argv) > 4 else "workspace/checkpoints/OpenDoor"  # from the repository root, PYTHONPATH=.
    src = PolicySource(kind="checkpoint", path=ck)
    pol = load_checkpoint(ck)
    if cell == "dish":
        specs = make_specs("OpenDoor", "unseen_category", "easy", n, seed=600000, categories=["dishwasher"], seed_set="dev")
    else:
        from afford_studio.eval.commands import _family
        specs = make_specs("OpenDoor", "seen_instance", "easy", n, seed=600000, seed_set="dev", family=_family("OpenDoor", "low_flap_cabinet"))
    opts = RunOptions(memory="workspace/memory")
    rows = []
    for sp in specs:
        ctrl = Prefix(PolicyController(pol, guidance_for(pol.cfg, src), label=src.label))
        r = run_episode(sp, ctrl, opts)
        rows.append(dict(instance=sp.instance, seed=sp.seed, success=r.success, max_opening=r.max_opening,
                         ever_grasped=r.ever_grasped, pitch=ctrl.pitch, error=r.error))
        print(rows[-1], flush=True)
        json.dump(rows, open(out, "w"))
    print(cell, sum(r["success"] for r in rows), "/", len(rows))
