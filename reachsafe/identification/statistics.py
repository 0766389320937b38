"""The statistics selection and its reports share: a covariance's correlation matrix, the interval quantile
of a cluster-robust estimate and the exact binomial interval of a rate."""

import numpy as np
from scipy import stats


def normalised(cov: np.ndarray) -> np.ndarray:
    """The correlation matrix of the covariance ``cov`` (a variance of 0 divides by 1e-150)."""
    scale = np.sqrt(np.maximum(np.diag(cov), 1e-300))
    return cov / np.outer(scale, scale)


def quantile95(clusters: int) -> float:
    """The two-sided 95 % quantile for a cluster-robust interval over ``clusters`` windows: Student's t with
    clusters - 1 degrees of freedom (normal quantiles under-cover with few clusters: 80 % for 6 windows,
    measured in tests/test_identify.py)."""
    return float(stats.t.ppf(0.975, max(clusters - 1, 1)))


def clopper_pearson(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """The exact (Clopper-Pearson) two-sided interval at ``level`` of a rate observed as ``k`` of ``n``.

    >>> from reachsafe.identification.statistics import clopper_pearson
    >>> lo, hi = clopper_pearson(0, 100)
    >>> lo, round(hi, 4)
    (0.0, 0.0362)
    """
    alpha = 1.0 - level
    lo = 0.0 if k == 0 else float(stats.beta.ppf(alpha / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(stats.beta.ppf(1 - alpha / 2, k + 1, n - k))
    return lo, hi
