"""
Linear probes: a ridge fit of a target on frozen features with held-out scores, and random-feature maps to compare
a learned representation against.

Under the linear-MDP factorisation (paper Sec. 3.1) every ``Q^π`` is linear in the spectral features φ, so how well
``Q ≈ φᵀη + c`` fits, out of sample, measures how much of that promise a learned φ keeps.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

__all__ = ["RandomFeatureMap", "RidgeFit", "relative_residual", "ridge_fit", "ridge_probe", "train_test_split"]


@dataclasses.dataclass(frozen=True)
class RidgeFit:
    """
    Scores of a ridge fit ``y ≈ Xη + c``.

    :param r2: Coefficient of determination on the held-out rows, ``1 − Σ(y − ŷ)² / Σ(y − ȳ)²`` (ȳ: their mean)
    :param relative_residual: ``‖y − ŷ‖ / ‖y‖`` on the held-out rows
    :param train_r2: R² on the rows the fit was made on
    :param train_relative_residual: ``‖y − ŷ‖ / ‖y‖`` on those rows
    :param n_train: Number of rows fitted on
    :param n_test: Number of held-out rows
    """

    r2: float
    relative_residual: float
    train_r2: float
    train_relative_residual: float
    n_train: int
    n_test: int

    def as_dict(self) -> dict[str, float | int]:
        """:return: The fields as a dict"""
        return dataclasses.asdict(self)


def _check_rows(features: np.ndarray, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    features = np.asarray(features, dtype=np.float64)
    targets = np.asarray(targets, dtype=np.float64)
    if features.ndim != 2 or targets.ndim != 1 or features.shape[0] != targets.shape[0]:
        shapes = f"{features.shape} and {targets.shape}"
        raise ValueError(f"Expected features of shape (n, m) and targets of shape (n,), got {shapes}")
    if not (np.isfinite(features).all() and np.isfinite(targets).all()):
        raise ValueError("Features and targets of a ridge fit must be finite")
    return features, targets


def ridge_fit(features: np.ndarray, targets: np.ndarray, ridge_lambda: float) -> tuple[np.ndarray, float]:
    """
    Ridge regression with an unpenalised intercept:
    ``min_{η, c} (1/n) Σ_i (y_i − x_iᵀη − c)² + λ‖η‖²`` (features and target centred, then
    ``η = (XᵀX + nλI)⁻¹ Xᵀy``). ``λ = 0`` is ordinary least squares (minimum-norm solution when ``m > n``).

    :param features: ``X``, shape ``(n, m)``
    :param targets: ``y``, shape ``(n,)``
    :param ridge_lambda: ``λ >= 0``, per sample (independent of ``n``)
    :return: ``(η, c)``
    """
    features, targets = _check_rows(features, targets)
    if not (ridge_lambda >= 0 and math.isfinite(ridge_lambda)):
        raise ValueError(f"ridge_lambda must be a finite float >= 0, got {ridge_lambda!r}")
    x_mean, y_mean = features.mean(axis=0), targets.mean()
    centred_x, centred_y = features - x_mean, targets - y_mean
    if ridge_lambda == 0:
        coef = np.linalg.lstsq(centred_x, centred_y, rcond=None)[0]
    else:
        n, m = centred_x.shape
        gram = centred_x.T @ centred_x + n * ridge_lambda * np.eye(m)
        coef = np.linalg.solve(gram, centred_x.T @ centred_y)
    return coef, float(y_mean - x_mean @ coef)


def relative_residual(targets: np.ndarray, predictions: np.ndarray) -> float:
    """:return: ``‖y − ŷ‖ / ‖y‖`` (``‖y − ŷ‖`` itself when ``y = 0``)"""
    norm = float(np.linalg.norm(targets))
    error = float(np.linalg.norm(np.asarray(targets) - np.asarray(predictions)))
    return error / norm if norm > 0 else error


def _r2(targets: np.ndarray, predictions: np.ndarray) -> float:
    total = float(np.sum((targets - targets.mean()) ** 2))
    residual = float(np.sum((targets - predictions) ** 2))
    if total == 0:
        return 1.0 if residual == 0 else float("-inf")
    return 1.0 - residual / total


def train_test_split(n: int, train_fraction: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """
    :param n: Number of rows
    :param train_fraction: Fraction of rows to fit on, in ``(0, 1)``; at least one row on each side
    :param rng: Random generator of the permutation
    :return: ``(train_indices, test_indices)``
    """
    if not 0 < train_fraction < 1:
        raise ValueError(f"train_fraction must be in (0, 1), got {train_fraction!r}")
    if n < 2:
        raise ValueError(f"A held-out probe needs at least 2 rows, got {n}")
    n_train = min(max(round(train_fraction * n), 1), n - 1)
    order = rng.permutation(n)
    return order[:n_train], order[n_train:]


def ridge_probe(
    features: np.ndarray,
    targets: np.ndarray,
    ridge_lambda: float = 1e-3,
    train_fraction: float = 0.75,
    seed: int = 0,
) -> RidgeFit:
    """
    Fit ``y ≈ Xη + c`` (:func:`ridge_fit`) on a random ``train_fraction`` of the rows and score it on the rest.

    :param features: ``X``, shape ``(n, m)``
    :param targets: ``y``, shape ``(n,)``
    :param ridge_lambda: ``λ`` of :func:`ridge_fit`
    :param train_fraction: Fraction of rows to fit on
    :param seed: Seed of the split
    :return: The held-out and in-sample scores
    """
    features, targets = _check_rows(features, targets)
    train, test = train_test_split(len(targets), train_fraction, np.random.default_rng(seed))
    coef, intercept = ridge_fit(features[train], targets[train], ridge_lambda)
    fitted = features[train] @ coef + intercept
    predicted = features[test] @ coef + intercept
    return RidgeFit(
        r2=_r2(targets[test], predicted),
        relative_residual=relative_residual(targets[test], predicted),
        train_r2=_r2(targets[train], fitted),
        train_relative_residual=relative_residual(targets[train], fitted),
        n_train=len(train),
        n_test=len(test),
    )


class RandomFeatureMap:
    """
    A fixed random feature map of an input ``x ∈ R^k``, standardised with statistics given once:

    * ``kind="rff"``: random Fourier features ``√(2/m) cos(Ω z + b)`` (Rahimi & Recht), ``z = (x − μ)/σ``,
      ``Ω ~ N(0, I/bandwidth²)`` of shape ``(m, k)``, ``b ~ U[0, 2π)``: a Gaussian-kernel baseline of ``m`` features;
    * ``kind="elu_rff"``: the Diff-SR critic's feature map with frozen random weights,
      ``ELU(W sin(Ω z + b))`` with ``Ω ~ N(0, I/(k·bandwidth²))`` of shape ``(n_frequencies, k)`` (so that ``ωᵀz``
      has about unit variance) and ``W ~ N(0, I/n_frequencies)`` of shape ``(m, n_frequencies)``.

    :param input_dim: ``k``
    :param output_dim: ``m``, the number of features
    :param kind: ``"rff"`` or ``"elu_rff"``
    :param n_frequencies: Number of frequencies of ``"elu_rff"`` (ignored for ``"rff"``, which has ``m``)
    :param bandwidth: Length scale of the kernel on the standardised input
    :param seed: Seed of ``Ω``, ``b`` and ``W``
    """

    KINDS = ("rff", "elu_rff")

    def __init__(
        self,
        input_dim: int,
        output_dim: int,
        kind: str = "rff",
        n_frequencies: int = 256,
        bandwidth: float = 1.0,
        seed: int = 0,
    ) -> None:
        if kind not in self.KINDS:
            raise ValueError(f"Unknown random feature kind {kind!r}: expected one of {list(self.KINDS)}")
        for name, value in (("input_dim", input_dim), ("output_dim", output_dim), ("n_frequencies", n_frequencies)):
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                raise ValueError(f"{name} must be an int > 0, got {value!r}")
        if not (bandwidth > 0 and math.isfinite(bandwidth)):
            raise ValueError(f"bandwidth must be a finite float > 0, got {bandwidth!r}")
        rng = np.random.default_rng(seed)
        self.kind, self.input_dim, self.output_dim = kind, input_dim, output_dim
        n_rows = output_dim if kind == "rff" else n_frequencies
        scale = bandwidth if kind == "rff" else bandwidth * math.sqrt(input_dim)
        self.frequencies = rng.normal(0.0, 1.0 / scale, size=(n_rows, input_dim))
        self.phases = rng.uniform(0.0, 2 * math.pi, size=n_rows)
        self.weights = rng.normal(0.0, 1.0 / math.sqrt(n_frequencies), size=(output_dim, n_frequencies))
        self.mean = np.zeros(input_dim)
        self.std = np.ones(input_dim)

    def fit(self, inputs: np.ndarray) -> RandomFeatureMap:
        """
        Set the standardisation ``(μ, σ)`` from ``inputs`` (constant columns keep ``σ = 1``).

        :param inputs: Shape ``(n, k)``
        :return: ``self``
        """
        inputs = self._check(inputs)
        std = inputs.std(axis=0)
        self.mean, self.std = inputs.mean(axis=0), np.where(std > 1e-12, std, 1.0)
        return self

    def _check(self, inputs: np.ndarray) -> np.ndarray:
        inputs = np.asarray(inputs, dtype=np.float64)
        if inputs.ndim != 2 or inputs.shape[1] != self.input_dim:
            raise ValueError(f"Expected inputs of shape (n, {self.input_dim}), got {inputs.shape}")
        return inputs

    def __call__(self, inputs: np.ndarray) -> np.ndarray:
        """
        :param inputs: Shape ``(n, k)``
        :return: Features of shape ``(n, m)``
        """
        projection = ((self._check(inputs) - self.mean) / self.std) @ self.frequencies.T + self.phases
        if self.kind == "rff":
            return math.sqrt(2.0 / self.output_dim) * np.cos(projection)
        hidden = np.sin(projection) @ self.weights.T
        return np.where(hidden > 0, hidden, np.expm1(np.minimum(hidden, 0.0)))  # ELU
