"""Success-rate statistics and the paper's numbers (docs/method.md, section 7) for side-by-side tables.

Every rate we report carries its episode count and a 95% Wilson score interval: with 30 episodes a cell
is only good to about +-15 points, which is the same order as most differences in the paper's tables.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Iterable

from afford_studio.assets.splits import SPLITS, TASKS, normalize_task  # noqa: F401  (SPLITS, TASKS re-exported)
from afford_studio.stats import wilson_interval  # noqa: F401  (re-exported: its home is afford_studio.stats)


@dataclass
class Rate:
    """A success rate with its count and 95% Wilson interval (fractions)."""

    successes: int
    n: int
    errors: int = 0  # episodes that crashed (counted as failures in ``n``)

    @property
    def rate(self) -> float:
        return self.successes / self.n if self.n else float("nan")

    @property
    def ci(self) -> tuple[float, float]:
        return wilson_interval(self.successes, self.n)

    def to_dict(self) -> dict:
        lo, hi = self.ci
        d = asdict(self)
        d.update(rate=self.rate, ci95=[lo, hi])
        return d

    def fmt(self, digits: int = 1) -> str:
        """``53.3 [36.1, 69.8] (16/30)`` in percent."""
        if self.n == 0:
            return "n/a (0 episodes)"
        lo, hi = self.ci
        s = f"{100 * self.rate:.{digits}f} [{100 * lo:.{digits}f}, {100 * hi:.{digits}f}] ({self.successes}/{self.n})"
        if self.errors:
            s += f" {self.errors} err"
        return s

    @classmethod
    def of(cls, successes: Iterable[bool], errors: Iterable[bool] | None = None) -> "Rate":
        s = [bool(x) for x in successes]
        e = 0 if errors is None else sum(bool(x) for x in errors)
        return cls(successes=sum(s), n=len(s), errors=e)


# ---------------------------------------------------------------------------------------------- paper
LEVELS = ("easy", "median", "hard")
# SPLITS and TASKS: afford_studio.assets.splits (re-exported here for the tables)

# Success rates in percent, from the AffordDP paper (CVPR 2025): its object-specific, unified and ablation tables.
PAPER = {
    "object_specific": {  # 30 demos of one object, noise levels easy / median / hard
        "PullDrawer": {"DP": (80.0, 16.7, 13.3), "DP3": (80.0, 13.3, 16.7), "AffordDP": (80.0, 33.3, 26.7)},
        "OpenDoor": {"DP": (76.7, 26.7, 30.0), "DP3": (66.7, 36.7, 20.0), "AffordDP": (90.0, 53.3, 50.0)},
    },
    "unified": {  # 5 objects x 20 demos; seen instance / unseen instance / unseen category
        "PullDrawer": {"DP": (20.7, 6.7, 3.3), "DP3": (41.3, 10.0, 3.3), "AffordDP": (90.0, 55.6, 73.3)},
        "OpenDoor": {"DP": (23.3, 17.5, 3.3), "DP3": (41.1, 5.0, 5.6), "AffordDP": (74.4, 52.5, 26.7)},
    },
    "ablation": {  # OpenDoor, unified; seen instance / unseen instance / unseen category
        "contact only": (72.2, 42.5, 17.8),
        "+ trajectory": (71.6, 50.0, 22.2),
        "+ guidance": (74.4, 52.5, 26.7),
    },
    "spatial": {"PullDrawer": {"DP3": (65, 1000), "AffordDP": (170, 1000)}},  # successes out of positions
}

# Our policy variants (afford_studio.policy.config.VARIANTS) -> the paper's row names.
VARIANT_TO_PAPER = {"dp3": "DP3", "afforddp": "AffordDP", "contact": "contact only", "contact_traj": "+ trajectory"}
ABLATION_ROWS = (("contact", "contact only"), ("contact_traj", "+ trajectory"), ("afforddp", "+ guidance"))


def canonical_task(name: str) -> str:
    """'pull_drawer', 'pulldrawer', 'PullDrawer' -> 'PullDrawer' (``assets.splits.normalize_task``); a name that
    is no task comes back unchanged, so a table can still carry it (it has no paper numbers)."""
    try:
        return normalize_task(name)
    except ValueError:
        return name


def paper_value(table: str, task: str, row: str, column: int) -> float | None:
    """One number (percent) of the paper's tables, or None when the paper has no such cell."""
    try:
        if table == "ablation":
            return PAPER["ablation"][row][column]
        return PAPER[table][canonical_task(task)][row][column]
    except (KeyError, IndexError):
        return None
