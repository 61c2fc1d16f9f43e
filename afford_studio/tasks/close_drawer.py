"""CloseDrawer: push an open drawer shut.

The designated drawer starts pulled out by 0.15-0.25 m (a uniform draw per episode, capped 1 mm inside the
drawer's travel); the episode succeeds when the drawer is back within 2 cm of closed, however it got there
(no grasp needed). The expert takes the drawer's handle on its front and moves it along its slide back to
closed; the ground-truth affordance is that contact on the open drawer's front and the inward path.
Objects: PullDrawer's splits (the same drawers, the other direction).
"""

from __future__ import annotations

from afford_studio.tasks import pull_drawer
from afford_studio.tasks.spec import TaskSpec

SPEC = TaskSpec(
    name="CloseDrawer",
    kind="drawer",
    goal="close",
    text="push the drawer closed",
    threshold=0.02,
    max_steps=250,
    needs_grasp=False,
    aliases=("close_drawer",),
    initial_opening=(0.15, 0.25),
    splits=pull_drawer.SPEC.splits,
    summary="push a drawer that starts 0.15-0.25 m open back to within 2 cm of closed",
)
