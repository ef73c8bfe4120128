"""Statistics of success rates: the Wilson score interval every table reports."""
from __future__ import annotations

import math
import numbers
from statistics import NormalDist
from typing import Any

from cnvae_suite.errors import CnvaeError


def _is_int(value: Any) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)




def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval (low, high) of a success rate, as fractions in [0, 1]."""
    if not _is_int(n) or n < 1:
        raise CnvaeError(f"number of trials is {n!r}; a success rate needs a whole number >= 1")
    if not _is_int(successes) or not 0 <= successes <= n:
        raise CnvaeError(f"successes is {successes!r}; expected a whole number from 0 to {n}")
    if not isinstance(confidence, numbers.Real) or not 0 < confidence < 1:
        raise CnvaeError(f"confidence is {confidence!r}; expected a number strictly between 0 and 1")
    z = NormalDist().inv_cdf(0.5 + confidence / 2)
    p = successes / n
    denominator = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denominator
    half_width = z / denominator * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    # At 0 and n the bounds are exactly 0 and 1; rounding must not push them past.
    low = 0.0 if successes == 0 else max(0.0, centre - half_width)
    high = 1.0 if successes == n else min(1.0, centre + half_width)
    return low, high
