"""Success-rate statistics and the paper's numbers (docs/method.md, section 7) for side-by-side tables.

Every rate we report carries its episode count and a 95% Wilson score interval: with 30 episodes a cell
is only good to about +-15 points, which is the same order as most differences in the paper's tables.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Iterable

from afford_studio.assets.splits import SPLITS, TASKS, normalize_task  # noqa: F401  (SPLITS, TASKS re-exported)
from afford_studio.stats import wilson_interval  # noqa: F401  (re-exported: its home is afford_studio.stats)
from afford_studio.tasks import get_task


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

# Success rates in percent, from the AffordDP paper (CVPR 2025): its object-specific, unified and ablation tables,
# gathered from the task modules (``TaskSpec.paper``): PAPER[table][task][method] = (values, ...), except the
# ablation table (one task's: PAPER["ablation"][row]) and "spatial" (successes out of positions).
PAPER = {
    "object_specific": {t: get_task(t).paper["object_specific"] for t in TASKS if "object_specific" in get_task(t).paper},
    "unified": {t: get_task(t).paper["unified"] for t in TASKS if "unified" in get_task(t).paper},
    "ablation": next((dict(get_task(t).paper["ablation"]) for t in TASKS if "ablation" in get_task(t).paper), {}),
    "spatial": {t: get_task(t).paper["spatial"] for t in TASKS if "spatial" in get_task(t).paper},
}
PAPER_TASKS = tuple(t for t in TASKS if t in PAPER["unified"])  # the tasks of the paper's tables (eval-suite's default)
ABLATION_TASK = next((t for t in TASKS if "ablation" in get_task(t).paper), TASKS[0])  # the task the paper ablates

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
