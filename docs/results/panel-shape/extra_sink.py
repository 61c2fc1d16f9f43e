"""Closed loop on sink-family instances beyond the 15 a family cell uses: instances START..STOP-1 of the SET's
range (family_instances(..., STOP)[START:STOP]), each REPEAT times, Easy, noise seeds EVAL_SET_SEEDS[SET] + START + i.
python extra_sink.py CHECKPOINT OUT.json SET START STOP REPEAT"""
import json, sys, os
sys.path.insert(0, os.getcwd())
from afford_studio.assets.families import family_instances
from afford_studio.eval.commands import resolve_source
from afford_studio.eval.episode import EpisodeSpec
from afford_studio.eval.runner import RunOptions, run_episodes
from afford_studio.eval.tables import rate_of
from afford_studio.seeds import EVAL_SET_SEEDS
import dataclasses
def main():
    ck, out, sset, a, b, rep = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4]), int(sys.argv[5]), int(sys.argv[6])
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    ents = family_instances("OpenDoor", "sink_cabinet", sset, b)[a:b]
    specs = [EpisodeSpec(task="OpenDoor", category=e.category, instance=int(e.seed), split="family", level="easy",
                         seed=EVAL_SET_SEEDS[sset] + a + i, part=e.part, affordance="transfer", episode=i)
             for i, e in enumerate(ents * rep)]
    src = resolve_source("checkpoint", ck, "afforddp", "default")
    res = run_episodes(specs, src, RunOptions(memory="workspace/memory"), workers=2, progress=False)
    rate = rate_of(res)
    tmp = out + ".tmp"
    with open(tmp, "w") as f:
        json.dump({"checkpoint": ck, "set": sset, "objects": [e.seed for e in ents], "rate": dataclasses.asdict(rate),
                   "episodes": [r.to_dict() for r in res]}, f, default=float)
    os.replace(tmp, out)
    print(out, sum(r.success for r in res), len(res))


if __name__ == "__main__":  # the episodes run in spawned worker processes
    main()
