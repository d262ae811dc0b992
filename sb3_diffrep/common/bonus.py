"""
Elliptical (UCB) exploration bonus of the paper's Algorithm 1 (linear-MDP optimism):

    Σ_n = λ I + Σ_{i≤n} φ_i φ_iᵀ,    b_n(s, a) = c · √(φ(s,a)ᵀ Σ_n⁻¹ φ(s,a)),

and the critic is trained on ``r + b_n``. Neither reference code implements it; it is off by default.

Because φ changes as ψ is learned, a stored sum of old ``φφᵀ`` would go stale. The covariance is therefore
estimated from the training minibatches, ``C ← (1 − ρ) C + ρ · ΦᵀΦ / B`` (a running second moment of the
*current* features over the replay data), and ``Σ_n = λ I + n · C`` with ``n`` the number of transitions in the
replay buffer. ``Σ_n⁻¹`` is recomputed (Cholesky) every ``update_interval`` gradient steps, so the per-step cost is
one ``d × d`` rank-B update and one ``B × d × d`` quadratic form.
"""

from __future__ import annotations

import torch as th
from torch import nn


class EllipticalBonus(nn.Module):
    """
    :param features_dim: Dimension of φ
    :param coef: Bonus scale ``c`` (> 0)
    :param regularization: ``λ`` (> 0)
    :param momentum: ``ρ`` of the running covariance, in ``(0, 1]``
    :param update_interval: Recompute ``Σ⁻¹`` every this many updates (>= 1)
    """

    covariance: th.Tensor
    precision: th.Tensor
    n_updates: th.Tensor

    def __init__(
        self,
        features_dim: int,
        coef: float,
        regularization: float = 1.0,
        momentum: float = 0.01,
        update_interval: int = 10,
    ) -> None:
        super().__init__()
        if not coef > 0:
            raise ValueError(f"ucb_coef must be > 0 to build the bonus, got {coef!r}")
        if not regularization > 0:
            raise ValueError(f"ucb_regularization (λ) must be > 0, got {regularization!r}")
        if not 0 < momentum <= 1:
            raise ValueError(f"ucb_momentum must be in (0, 1], got {momentum!r}")
        if not isinstance(update_interval, int) or update_interval < 1:
            raise ValueError(f"ucb_update_interval must be an int >= 1, got {update_interval!r}")
        self.coef = float(coef)
        self.regularization = float(regularization)
        self.momentum = float(momentum)
        self.update_interval = update_interval
        self.register_buffer("covariance", th.zeros(features_dim, features_dim))
        self.register_buffer("precision", th.eye(features_dim) / regularization)
        self.register_buffer("n_updates", th.zeros((), dtype=th.long))

    @th.no_grad()
    def update(self, features: th.Tensor, n_samples: int) -> None:
        """
        Fold a minibatch of features into the running covariance and refresh ``Σ⁻¹`` when due.

        :param features: φ of the minibatch, shape ``(B, d)``
        :param n_samples: ``n``, the number of transitions the covariance stands for (replay-buffer size)
        """
        batch_moment = features.T @ features / features.shape[0]
        if int(self.n_updates) == 0:
            self.covariance.copy_(batch_moment)
        else:
            self.covariance.lerp_(batch_moment, self.momentum)
        if int(self.n_updates) % self.update_interval == 0:
            eye = th.eye(self.covariance.shape[0], device=self.covariance.device, dtype=self.covariance.dtype)
            sigma = self.regularization * eye + n_samples * self.covariance
            self.precision.copy_(th.cholesky_inverse(th.linalg.cholesky(sigma)))
        self.n_updates += 1

    @th.no_grad()
    def forward(self, features: th.Tensor) -> th.Tensor:
        """
        :param features: φ(s, a), shape ``(B, d)``
        :return: ``b = c √(φᵀ Σ⁻¹ φ)``, shape ``(B, 1)``
        """
        quadratic = ((features @ self.precision) * features).sum(dim=-1, keepdim=True)
        return self.coef * quadratic.clamp_min(0.0).sqrt()
