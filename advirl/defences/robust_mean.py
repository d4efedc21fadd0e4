"""Robust estimates of a mean from ``N`` points in ``R^d``, and the defences built on them.

* :func:`trimmed_mean` — coordinate-wise: in each coordinate, drop the ``⌊βN⌋`` smallest and
  the ``⌊βN⌋`` largest values and average the rest. A planted fraction below ``β`` of
  outliers, extreme in the coordinates they corrupt, is removed exactly.
* :func:`geometric_median` — ``argmin_m Σ_n ‖x_n − m‖_2`` by Weiszfeld's iteration
  ``m ← Σ_n w_n x_n / Σ_n w_n``, ``w_n = 1/max(‖x_n − m‖, η)``, from the coordinate-wise
  median, until the step is below ``tol`` (relative to the data's scale). Breakdown point ½.
* :func:`median_of_means` — split the points into ``k`` blocks of a seeded random
  permutation, average each block, and take the geometric median of the ``k`` block means
  (Minsker 2015): while fewer than half the blocks hold an outlier, the outliers cannot
  carry the estimate far.
"""

from __future__ import annotations

import numpy as np

from advirl.defences.base import EstimatorDefence

#: Weiszfeld's floor on a distance, relative to the data's scale: a point at the iterate gets a finite weight.
DISTANCE_FLOOR = 1e-12


def check_fraction(name: str, value: float, upper: float = 0.5) -> float:
    """``value`` as a float in ``[0, upper)``, else a ``ValueError`` naming ``defence.<name>``."""
    if not 0 <= value < upper:
        raise ValueError(f"defence.{name}: must lie in [0, {upper:g}), got {value}")
    return float(value)


def check_count(name: str, value: int) -> int:
    if isinstance(value, bool) or int(value) != value or value < 1:
        raise ValueError(f"defence.{name}: must be an integer >= 1, got {value}")
    return int(value)


def trimmed_mean(x: np.ndarray, beta: float) -> np.ndarray:
    """Coordinate-wise mean of ``x`` ``(N, d)`` after dropping ``⌊βN⌋`` values from each end."""
    n = x.shape[0]
    cut = int(np.floor(beta * n))
    if 2 * cut >= n:
        raise ValueError(f"trimmed_mean: beta={beta} trims all {n} points")
    return np.sort(x, axis=0)[cut : n - cut].mean(axis=0)


def geometric_median(x: np.ndarray, tol: float = 1e-8, max_iter: int = 1000) -> np.ndarray:
    """The geometric median of the rows of ``x`` (module docstring)."""
    scale = max(float(np.abs(x - x.mean(axis=0)).max()), 1e-300)
    m = np.median(x, axis=0)
    for _ in range(max_iter):
        weights = 1.0 / np.maximum(np.linalg.norm(x - m, axis=1), DISTANCE_FLOOR * scale)
        step = weights @ x / weights.sum() - m
        m = m + step
        if np.linalg.norm(step) <= tol * scale:
            break
    return m


def median_of_means(x: np.ndarray, blocks: int, rng: np.random.Generator, tol: float = 1e-8) -> np.ndarray:
    """Geometric median of the means of ``blocks`` blocks of a random permutation of the rows."""
    n = x.shape[0]
    if blocks > n:
        raise ValueError(f"median_of_means: {blocks} blocks need at least as many points, got {n}")
    parts = np.array_split(rng.permutation(n), blocks)
    return geometric_median(np.stack([x[part].mean(axis=0) for part in parts]), tol)


class TrimmedMean(EstimatorDefence):
    """Coordinate-wise trimmed mean of the feature counts, ``β`` from each side.

    Args:
        beta: the trim fraction per side, in ``[0, 0.5)``; ``0`` is the plain mean.
    """

    name = "trimmed_mean"

    def __init__(self, beta: float = 0.2):
        self.beta = check_fraction("beta", beta)

    def estimate(self, counts, rng):
        return trimmed_mean(counts, self.beta)


class GeometricMedian(EstimatorDefence):
    """The geometric median of the feature counts (Weiszfeld).

    Args:
        tol: stop when a step is below ``tol`` times the data's scale.
        max_iter: iteration cap.
    """

    name = "geometric_median"

    def __init__(self, tol: float = 1e-8, max_iter: int = 1000):
        if not tol > 0:
            raise ValueError(f"defence.tol: must be > 0, got {tol}")
        self.tol = float(tol)
        self.max_iter = check_count("max_iter", max_iter)

    def estimate(self, counts, rng):
        return geometric_median(counts, self.tol, self.max_iter)


class MedianOfMeans(EstimatorDefence):
    """Median of means: the geometric median of ``k`` block means of the feature counts.

    Args:
        blocks: ``k ≥ 1``; ``1`` is the plain mean.
    """

    name = "median_of_means"

    def __init__(self, blocks: int = 10):
        self.blocks = check_count("blocks", blocks)

    def estimate(self, counts, rng):
        return median_of_means(counts, self.blocks, rng)
