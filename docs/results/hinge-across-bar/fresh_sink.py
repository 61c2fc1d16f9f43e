"""Closed loop on sink-family instances no run has used: test-range instances 15-29 (family_instances(..., 30)[15:]),
each twice (30 episodes), Easy, noise seeds 700 015 + i. python fresh_sink.py CHECKPOINT OUT.json"""
import json, sys, os
sys.path.insert(0, os.getcwd())
from afford_studio.assets.families import family_instances
from afford_studio.eval.commands import resolve_source
from afford_studio.eval.episode import EpisodeSpec
from afford_studio.eval.runner import RunOptions, run_episodes
from afford_studio.eval.tables import rate_of
import dataclasses
def main():
    ck, out = sys.argv[1], sys.argv[2]
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)  # before the episodes, not after them
    ents = family_instances("OpenDoor", "sink_cabinet", "test", 30)[15:30]
    specs = [EpisodeSpec(task="OpenDoor", category=e.category, instance=int(e.seed), split="family", level="easy",
                         seed=700_015 + i, part=e.part, affordance="transfer", episode=i)
             for i, e in enumerate(ents + ents)]
    src = resolve_source("checkpoint", ck, "afforddp", "default")
    res = run_episodes(specs, src, RunOptions(memory="workspace/memory"), workers=2, progress=False)
    rate = rate_of(res)
    tmp = out + ".tmp"
    with open(tmp, "w") as f:
        json.dump({"checkpoint": ck, "objects": [e.seed for e in ents], "rate": dataclasses.asdict(rate),
                   "episodes": [r.to_dict() for r in res]}, f, default=float)
    os.replace(tmp, out)
    print(out, sum(r.success for r in res), len(res))


if __name__ == "__main__":  # the episodes run in spawned worker processes
    main()
