"""Statistics of per-seed scores."""

from __future__ import annotations

import numpy as np


def interquartile_mean_ci(values: np.ndarray, seed: int = 0) -> tuple[float, float, float]:
    """
    Interquartile mean of per-seed scores with a 95% percentile-bootstrap confidence interval (rliable's statistic
    for one task; rliable itself does not import with pandas 3, so scipy computes it).

    :param values: One score per seed
    :param seed: Seed of the bootstrap
    :return: ``(iqm, low, high)``
    """
    from scipy import stats

    def iqm(sample: np.ndarray, axis: int = -1) -> np.ndarray:
        return stats.trim_mean(sample, 0.25, axis=axis)

    result = stats.bootstrap((values,), iqm, n_resamples=2000, confidence_level=0.95, method="percentile", random_state=seed)
    return float(iqm(values)), float(result.confidence_interval.low), float(result.confidence_interval.high)
