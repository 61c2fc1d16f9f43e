"""OpenDoor: open the designated door at least 30 degrees with its handle grasped.

Training categories are side-hinged (cabinet, microwave, wall cabinet); the unseen categories add a tall
side-hinged door (refrigerator) and drop-down doors (oven, dishwasher). The extended protocol adds 5 flap
cabinets (bottom-hinged) to training, the scaled protocol about 20 instances per training category, the
families protocol training instances of three families whose doors reach further than any other training door
(wide side-hinged doors, 0.42-0.6 m hinge to handle; flaps hinged just above the floor; tall tilt-out fronts
hinged at the floor, 0.44-0.6 m hinge to handle).
"""

from __future__ import annotations

import math

from afford_studio.tasks.spec import TaskSpec

SPEC = TaskSpec(
    name="OpenDoor",
    kind="door",
    goal="open",
    text="open the door",
    threshold=math.radians(30.0),
    max_steps=300,
    aliases=("open_door",),
    splits={
        "seen_instance": (("cabinet", 0), ("cabinet", 1), ("microwave", 0), ("microwave", 1), ("wall_cabinet", 0)),
        "unseen_instance": (("cabinet", 100), ("cabinet", 101), ("microwave", 100), ("microwave", 101), ("wall_cabinet", 100)),
        "unseen_category": (("refrigerator", 0), ("refrigerator", 1), ("oven", 0), ("dishwasher", 0), ("dishwasher", 1)),
    },
    extra_train=tuple(("flap_cabinet", s) for s in range(5)),
    scaled_train=(("cabinet", 200, 18), ("microwave", 200, 18), ("wall_cabinet", 200, 18), ("flap_cabinet", 5, 15)),
    family_train=(("wide_door_cabinet", 25), ("low_flap_cabinet", 25), ("tilt_front_cabinet", 25)),
    handle_train=(("bar_door_cabinet", 0, 20), ("tight_bar_front_cabinet", 0, 30)),
    paper={  # AffordDP (CVPR 2025), success in percent
        "object_specific": {"DP": (76.7, 26.7, 30.0), "DP3": (66.7, 36.7, 20.0), "AffordDP": (90.0, 53.3, 50.0)},
        "unified": {"DP": (23.3, 17.5, 3.3), "DP3": (41.1, 5.0, 5.6), "AffordDP": (74.4, 52.5, 26.7)},
        "ablation": {"contact only": (72.2, 42.5, 17.8), "+ trajectory": (71.6, 50.0, 22.2),
                     "+ guidance": (74.4, 52.5, 26.7)},
    },
    summary="grasp the door's handle and swing it open >= 30 deg",
)
