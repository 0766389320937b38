"""The statistics selection and its reports share: a covariance's correlation matrix and the interval quantile
of a cluster-robust estimate."""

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
