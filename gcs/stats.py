"""Small statistics the loops take every tick (pure).

``np.median`` costs 30-50 us a call whatever the size (its generic reduction machinery); the
supervisors take several medians a tick, which at 16 vehicles was a tenth of a lockstep
flight's bridge time. These give the same values in a few microseconds.
"""

from __future__ import annotations

import statistics
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

_SORT_BELOW = 64  # shorter than this, the standard library's sort beats numpy's call overhead


def median(values: Sequence[float] | NDArray[np.float64]) -> float:
    """The median of ``values`` (non-empty), as ``np.median`` computes it: the middle value,
    or the mean of the two middle ones for an even count; NaN if any value is NaN."""
    n = len(values)
    if n == 0:
        raise ValueError("values: expected at least one number, got none")
    if n < _SORT_BELOW:
        s = values.tolist() if isinstance(values, np.ndarray) else values
        if any(x != x for x in s):  # a NaN: np.median's answer (a sort would not say it)
            return float("nan")
        return float(statistics.median(s))  # the mean of the two middle ones: (a + b) / 2, as numpy
    k = n // 2
    a = np.asarray(values, dtype=float)
    if np.isnan(a).any():
        return float("nan")
    if n % 2:
        return float(np.partition(a, k)[k])
    p = np.partition(a, (k - 1, k))
    return 0.5 * (float(p[k - 1]) + float(p[k]))


def nanmedian(values: NDArray[np.float64]) -> float:
    """The median of the finite-or-infinite, not-NaN entries of ``values`` (``np.nanmedian``);
    NaN when every entry is NaN."""
    a = np.asarray(values, dtype=float)
    kept = a[~np.isnan(a)]
    return median(kept) if len(kept) else float("nan")
