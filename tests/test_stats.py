"""The loops' fast medians give numpy's values, NaN and infinities included."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from gcs.stats import median, nanmedian

pytestmark = pytest.mark.deterministic


def _same(a: float, b: float) -> bool:
    return a == b or (np.isnan(a) and np.isnan(b))


def test_median_and_nanmedian_equal_numpys_on_lists_and_arrays() -> None:
    rng = np.random.default_rng(0)
    for _ in range(3000):
        n = int(rng.integers(1, 300))  # both sides of the sort / partition switch
        a = np.round(rng.normal(size=n), int(rng.integers(0, 3)))  # ties too
        for value in (np.inf, -np.inf, np.nan):
            if rng.random() < 0.15:
                a[rng.integers(0, n, size=int(rng.integers(1, 3)))] = value
        assert _same(median(a), float(np.median(a))), a
        assert _same(median(a.tolist()), float(np.median(a))), a
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN slice
            want = float(np.nanmedian(a))
        assert _same(nanmedian(a), want), a
    assert np.isnan(nanmedian(np.full(4, np.nan)))
    with pytest.raises(ValueError, match="values: expected at least one number, got none"):
        median([])
