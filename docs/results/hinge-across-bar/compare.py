"""Dev cells of the bar-door candidate against the shipped routed checkpoint, episode by episode.
Run from this folder: python compare.py"""
import gzip
import json

CELLS = ["sink", "tall", "mixed", "wide", "lowflap", "dish", "seen", "unseen", "unseencat"]
total_a = total_b = 0
for c in CELLS:
    a = json.load(gzip.open(f"../routed-opendoor/dev_routed_{c}.json.gz"))
    b = json.load(gzip.open(f"dev_bardoor_{c}.json.gz"))
    sa, sb = a["cell"]["rate"]["successes"], b["cell"]["rate"]["successes"]
    total_a, total_b = total_a + sa, total_b + sb
    flips = [(x["spec"]["category"], x["spec"]["instance"], "won" if y["success"] else "lost")
             for x, y in zip(a["episodes"], b["episodes"]) if x["success"] != y["success"]]
    print(f"{c:10s} shipped {sa:2d}  candidate {sb:2d} of {b['cell']['rate']['n']}  {flips}")
print(f"total      shipped {total_a}  candidate {total_b}")
