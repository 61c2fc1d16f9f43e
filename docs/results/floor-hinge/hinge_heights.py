"""The transferred hinge's height (m above the robot base) of every dev episode whose trajectory turns about
a lying hinge, read from eval JSON files (default: the routed release's dev cells); `python hinge_heights.py
[files...] > hinge_heights.out`. Columns: category, then (height, success, contact height) per episode."""
import collections
import glob
import gzip
import json
import sys

import numpy as np

from afford_studio.affordance.motion import hinge_height, motion_kind

files = sys.argv[1:] or sorted(glob.glob("docs/results/routed-opendoor/dev_routed_*.json.gz"))
for f in files:
    d = json.load(gzip.open(f) if f.endswith(".gz") else open(f))
    rows = collections.defaultdict(list)
    for e in d["episodes"]:
        c, t = np.array(e["contact"]), np.array(e["trajectory"])
        k = motion_kind(t, c)
        key = e["spec"]["category"] + ("" if k in ("horizontal_hinge", "floor_hinge") else f" ({k})")
        rows[key].append(None if "(" in key else (round(hinge_height(t, c), 3), bool(e["success"]), round(float(c[2]), 2)))
    print(f.split("/")[-1])
    for cat, v in rows.items():
        print("   ", cat, len(v) if v[0] is None else sorted(v))
