"""Statistics: confidence intervals, pairwise tests, corrections, effect sizes (NumPy + SciPy).

Every function takes plain NumPy arrays (host side).
"""

from __future__ import annotations

import numpy as np
from scipy import stats as scipy_stats


def mean_confidence_interval(values, confidence: float = 0.95, axis: int = 0):
    """Mean and t-based ``confidence`` interval of the mean along ``axis``.

    ``mean ± t_{(1+c)/2, n-1} · s / sqrt(n)`` with ``s`` the sample standard deviation
    (``ddof=1``). Returns ``(mean, low, high)``; the interval is NaN-free only for ``n >= 2``.
    """
    values = np.asarray(values, dtype=np.float64)
    count = values.shape[axis]
    mean = values.mean(axis=axis)
    if count < 2:
        nan = np.full_like(mean, np.nan)
        return mean, nan, nan
    half = scipy_stats.t.ppf((1 + confidence) / 2, count - 1) * scipy_stats.sem(values, axis=axis)
    return mean, mean - half, mean + half
