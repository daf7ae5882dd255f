"""The statistics of the comparison: spread, interval and a paired test over seeds.

Why these: the seeds are few (5 or 10 per task), so the spread is the **sample** standard deviation
(ddof 1), the interval Student's t (95 %), and methods are compared **paired** over the seeds they
share (every method of a seed starts from the same Θ0 and environment), by the Wilcoxon
signed-rank test (exact, two-sided; scipy): no assumption of normal differences. With n pairs
its smallest p is 2 / 2ⁿ — 0.0625 for five seeds — so five seeds can never be significant at
0.05, which the table says instead of a p that cannot be reached.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

#: the significance level of the comparison's tests
ALPHA = 0.05


def describe(values: Sequence[float]) -> dict:
    """n, mean, sample std (ddof 1; NaN for one value) and the 95 % t interval of the mean."""
    from scipy import stats

    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], float)
    n = len(x)
    if n == 0:
        return {"n": 0, "mean": math.nan, "std": math.nan, "ci95": [math.nan, math.nan]}
    mean = float(x.mean())
    if n == 1:
        return {"n": 1, "mean": mean, "std": math.nan, "ci95": [math.nan, math.nan]}
    std = float(x.std(ddof=1))
    half = float(stats.t.ppf(0.975, n - 1)) * std / math.sqrt(n)
    return {"n": n, "mean": mean, "std": std, "ci95": [mean - half, mean + half]}


def smallest_p(n: int) -> float:
    """The smallest two-sided p of an exact signed-rank test on n non-zero pairs."""
    return min(1.0, 2.0 / 2.0 ** n) if n > 0 else 1.0


def paired_test(a: Sequence[float], b: Sequence[float]) -> dict:
    """Wilcoxon signed-rank test of a against b, paired element by element.

    Returns n, the median and mean of a − b, p (None where no test is possible: fewer than one
    non-zero difference), whether p < `ALPHA`, and whether the test could have been significant
    at all with this n (``reachable``)."""
    from scipy import stats

    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape:
        raise ValueError(f"paired samples must have the same length, got {len(a)} and {len(b)}")
    d = a - b
    nonzero = int(np.count_nonzero(d))
    out = {"n": int(len(d)), "median_diff": float(np.median(d)) if len(d) else math.nan,
           "mean_diff": float(d.mean()) if len(d) else math.nan, "p": None, "significant": False,
           "reachable": smallest_p(nonzero) < ALPHA, "test": "wilcoxon signed-rank, exact, two-sided"}
    if nonzero == 0:
        return out
    p = float(stats.wilcoxon(a, b, alternative="two-sided", method="exact").pvalue)
    return out | {"p": p, "significant": p < ALPHA}
