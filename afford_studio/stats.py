"""The one Wilson score interval of the project (pure arithmetic, no imports of the project).

Every success rate and wrong-part rate the project reports carries a 95 % Wilson score interval: closed-loop
tables (:mod:`afford_studio.eval.stats`) and the transfer benchmark (:mod:`afford_studio.affordance.bench`)
both take it from here, so the two kinds of table agree to the last digit.
"""

from __future__ import annotations

import math


def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """95% (by default) Wilson score interval of a binomial proportion, as fractions in [0, 1].

    With p = successes / n: ``(p + z^2/2n +- z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n)``. ``n == 0`` gives the
    uninformative interval (0, 1); the ends are exact (0 successes give a lower bound of exactly 0)."""
    if n < 0 or successes < 0 or successes > n:
        raise ValueError(f"need 0 <= successes <= n, got successes={successes} n={n}")
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    z2 = z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1.0 - p) / n + z2 / (4 * n * n)) / denom
    # exact at the ends (floating point would give 1e-17 instead of 0)
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return lo, hi
