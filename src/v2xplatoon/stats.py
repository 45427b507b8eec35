"""Paired statistics for common-random-number comparisons."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy import stats as st

__all__ = ["Interval", "mean_interval", "paired_difference"]


@dataclass(frozen=True)
class Interval:
    """A mean with a two-sided Student-t confidence interval."""

    mean: float
    low: float
    high: float
    n: int
    confidence: float

    def to_dict(self) -> dict[str, float]:
        """Plain dict for JSON/CSV."""
        return asdict(self)

    def __str__(self) -> str:
        return f"{self.mean:+.4f} [{self.low:+.4f}, {self.high:+.4f}]"


def mean_interval(x: ArrayLike, confidence: float = 0.95) -> Interval:
    """Mean of ``x (n,)`` with a t-interval (degenerate, width 0, when n = 1)."""
    a = np.asarray(x, dtype=np.float64).ravel()
    if a.size == 0:
        raise ValueError("mean_interval: needs at least one value")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence: must be in (0, 1), got {confidence}")
    m = float(a.mean())
    if a.size == 1:
        return Interval(m, m, m, 1, confidence)
    half = (
        float(st.t.ppf(0.5 + confidence / 2, a.size - 1)) * float(a.std(ddof=1)) / math.sqrt(a.size)
    )
    return Interval(m, m - half, m + half, int(a.size), confidence)


def paired_difference(a: ArrayLike, b: ArrayLike, confidence: float = 0.95) -> Interval:
    """Mean of ``a - b`` over common episodes (same random numbers), with a t-interval."""
    x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if x.shape != y.shape:
        raise ValueError(f"paired_difference: shapes differ, {x.shape} vs {y.shape}")
    return mean_interval(x - y, confidence)
