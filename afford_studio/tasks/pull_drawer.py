"""PullDrawer: pull the designated drawer out at least 0.15 m with its handle grasped.

Training categories: drawer cabinet, base cabinet; unseen categories: kitchen island, oven (the range's
storage drawer).
"""

from __future__ import annotations

from afford_studio.tasks.spec import TaskSpec

SPEC = TaskSpec(
    name="PullDrawer",
    kind="drawer",
    goal="open",
    text="pull the drawer open",
    threshold=0.15,
    max_steps=250,
    aliases=("pull_drawer",),
    splits={
        "seen_instance": (("drawer_cabinet", 0), ("drawer_cabinet", 1), ("drawer_cabinet", 2), ("base_cabinet", 0),
                          ("base_cabinet", 1)),
        "unseen_instance": (("drawer_cabinet", 100), ("drawer_cabinet", 101), ("drawer_cabinet", 102),
                            ("base_cabinet", 100), ("base_cabinet", 101)),
        "unseen_category": (("kitchen_island", 0), ("kitchen_island", 1), ("kitchen_island", 2), ("oven", 0), ("oven", 1)),
    },
    # the scaled protocol: with the 3 + 2 training objects, 20 instances of each training category
    scaled_train=(("drawer_cabinet", 200, 17), ("base_cabinet", 200, 18)),
    paper={  # AffordDP (CVPR 2025), success in percent; "spatial": successes out of object positions
        "object_specific": {"DP": (80.0, 16.7, 13.3), "DP3": (80.0, 13.3, 16.7), "AffordDP": (80.0, 33.3, 26.7)},
        "unified": {"DP": (20.7, 6.7, 3.3), "DP3": (41.3, 10.0, 3.3), "AffordDP": (90.0, 55.6, 73.3)},
        "spatial": {"DP3": (65, 1000), "AffordDP": (170, 1000)},
    },
    summary="grasp the drawer's handle and pull it out >= 0.15 m",
)
