"""Statistics of per-seed scores."""

from __future__ import annotations

import numpy as np


def interquartile_mean(values: np.ndarray, axis: int = 0) -> np.ndarray:
    """:return: The interquartile mean (25% trimmed mean) along ``axis`` (the mean for fewer than 4 values)"""
    from scipy import stats

    return stats.trim_mean(values, 0.25, axis=axis)


def interquartile_mean_ci(values: np.ndarray, seed: int = 0) -> tuple[float, float, float]:
    """
    :func:`interquartile_mean` of per-seed scores with a 95% percentile-bootstrap confidence interval (rliable's
    statistic for one task; rliable itself does not import with pandas 3, so scipy computes it).

    :param values: One score per seed
    :param seed: Seed of the bootstrap
    :return: ``(iqm, low, high)``
    """
    from scipy import stats

    result = stats.bootstrap(
        (values,), interquartile_mean, n_resamples=2000, confidence_level=0.95, method="percentile", random_state=seed
    )
    return float(interquartile_mean(values)), float(result.confidence_interval.low), float(result.confidence_interval.high)


def area_under_curve(steps: np.ndarray, returns: np.ndarray) -> float:
    """
    Area under a learning curve, normalised: the trapezoid integral of the evaluation returns over env steps from the
    first to the last evaluation, divided by that span. It is an average return over training (return units): higher
    means better and earlier learning. A single evaluation gives its return.

    :param steps: Env steps of the evaluations
    :param returns: Evaluation returns
    :return: The normalised area
    """
    if len(steps) < 2:
        return float(returns[0])
    from scipy.integrate import trapezoid

    return float(trapezoid(returns, steps) / (steps[-1] - steps[0]))


def steps_to_reach(steps: np.ndarray, curve: np.ndarray, target: float) -> int | None:
    """:return: The first evaluation step at which ``curve`` is >= ``target``, ``None`` if it never is"""
    reached = np.flatnonzero(curve >= target)
    return int(steps[reached[0]]) if len(reached) else None


def ratio_of_means_ci(numerator: np.ndarray, denominator: np.ndarray, seed: int = 0) -> tuple[float, float, float]:
    """
    ``mean(numerator) / mean(denominator)`` with a 95% percentile-bootstrap confidence interval, the two samples
    resampled independently (e.g. per-seed returns on a masked task over those on its fully observed task).

    :param numerator: One score per seed
    :param denominator: One score per seed (its mean must be > 0)
    :param seed: Seed of the bootstrap
    :return: ``(ratio, low, high)``; the interval is ``(nan, nan)`` when a sample has fewer than 2 seeds, or when a
        seed of the denominator is <= 0: resamples of it then reach a mean <= 0, where the ratio diverges or flips sign,
        so the percentile interval would mean nothing
    :raises ValueError: If the denominator's mean is not positive (a ratio of returns then means nothing)
    """
    from scipy import stats

    if np.mean(denominator) <= 0:
        raise ValueError(f"The denominator's mean must be > 0 for a ratio, got {np.mean(denominator)}")

    def ratio(top: np.ndarray, bottom: np.ndarray, axis: int = -1) -> np.ndarray:
        return np.mean(top, axis=axis) / np.mean(bottom, axis=axis)

    if min(len(numerator), len(denominator)) < 2 or np.min(denominator) <= 0:
        return float(ratio(numerator, denominator)), float("nan"), float("nan")
    result = stats.bootstrap(
        (numerator, denominator), ratio, n_resamples=2000, confidence_level=0.95, method="percentile", random_state=seed
    )
    return float(ratio(numerator, denominator)), float(result.confidence_interval.low), float(result.confidence_interval.high)
