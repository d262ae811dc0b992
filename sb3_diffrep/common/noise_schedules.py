"""
Noise schedules and the forward (perturbation) kernel of Diff-SR.

The perturbed transition kernel of the paper (Sec. 3, "perturbed kernel") is

    q_β(s̃′ | s′) = N(s̃′; √ᾱ_β · s′, σ² (1 − ᾱ_β) I),

i.e. a variance-preserving (VP) kernel whose noise is scaled by ``σ`` (``noise_scale``). A schedule is a
table of ``ᾱ_k`` (``alpha_bar``) for ``k = 0 .. n_levels - 1``, ordered from the least to the most noisy
level; noise levels are sampled uniformly from the table during training.
"""

from __future__ import annotations

import math

import numpy as np
import torch as th

NOISE_SCHEDULES = ("beta_cdf", "vp", "linear", "cosine")


def beta_cdf_alpha_bar(n_levels: int, a: float = 0.3, b: float = 0.1) -> np.ndarray:
    """
    Beta-CDF schedule of the 2024 Diff-SR MuJoCo code (rl-rep ``diffsrsac_agent.py``):
    ``ᾱ_k = 1 − I_{x_k}(a, b)`` with ``x = linspace(0, 1, n_levels)`` and ``I`` the regularised incomplete
    beta function (the CDF of ``Beta(a, b)``). The two end points (``ᾱ = 1`` and ``ᾱ = 0``) are clipped to
    their neighbours ``[ᾱ_{K−2}, ᾱ_1]``, as in the reference, so that no level is noise-free or pure noise.
    With the defaults, ``ᾱ ∈ [0.391, 0.967]``: a low-noise schedule.

    :param n_levels: Number of noise levels ``K`` (>= 3)
    :param a: First shape parameter of the Beta distribution
    :param b: Second shape parameter of the Beta distribution
    :return: ``ᾱ`` of shape ``(K,)``, decreasing
    """
    from scipy.special import betainc

    x = np.linspace(0.0, 1.0, n_levels)
    alpha_bar = 1.0 - betainc(a, b, x)
    return np.clip(alpha_bar, alpha_bar[-2], alpha_bar[1])


def vp_alpha_bar(n_levels: int, beta_min: float = 0.1, beta_max: float = 10.0) -> np.ndarray:
    """
    Discretised variance-preserving SDE of Song et al. (2021), as used by the 2025 Diff-SR code
    (spectral-rl2 ``ddpm.py``): ``β_t = 1 − exp(−β_min/T − (β_max − β_min)(2t − 1)/(2T²))`` for
    ``t = 1..T`` and ``ᾱ_t = Π_{i≤t}(1 − β_i)``. With ``T = 50``, ``ᾱ`` goes from 0.996 down to 0.0064.

    :param n_levels: Number of noise levels ``T``
    :param beta_min: β(0) of the continuous VP SDE
    :param beta_max: β(1) of the continuous VP SDE
    :return: ``ᾱ`` of shape ``(T,)``, decreasing
    """
    t = np.arange(1, n_levels + 1, dtype=np.float64)
    betas = 1.0 - np.exp(-beta_min / n_levels - 0.5 * (beta_max - beta_min) * (2 * t - 1) / n_levels**2)
    return np.cumprod(1.0 - betas)


def linear_alpha_bar(n_levels: int, beta_start: float = 1e-4, beta_end: float = 0.02) -> np.ndarray:
    """
    DDPM's linear β schedule (Ho et al., 2020), used by the Diff-SR image code:
    ``β = linspace(beta_start, beta_end, K)`` and ``ᾱ_t = Π_{i≤t}(1 − β_i)``.

    :param n_levels: Number of noise levels ``K``
    :param beta_start: First β
    :param beta_end: Last β
    :return: ``ᾱ`` of shape ``(K,)``, decreasing
    """
    betas = np.linspace(beta_start, beta_end, n_levels, dtype=np.float64)
    return np.cumprod(1.0 - betas)


def cosine_alpha_bar(n_levels: int, offset: float = 0.008, max_beta: float = 0.999) -> np.ndarray:
    """
    Cosine schedule of Nichol & Dhariwal (2021): ``ᾱ(t) = f(t)/f(0)`` with
    ``f(t) = cos²(((t/T) + s)/(1 + s) · π/2)``, each β clipped to ``max_beta``.

    :param n_levels: Number of noise levels ``T``
    :param offset: The small offset ``s``
    :param max_beta: Upper bound of each β (avoids a singular last level)
    :return: ``ᾱ`` of shape ``(T,)``, decreasing
    """

    def f(t: np.ndarray) -> np.ndarray:
        return np.cos((t / n_levels + offset) / (1 + offset) * math.pi / 2) ** 2

    t = np.arange(n_levels + 1, dtype=np.float64)
    alpha_bar = f(t) / f(np.zeros(1))
    betas = np.clip(1.0 - alpha_bar[1:] / alpha_bar[:-1], 0.0, max_beta)
    return np.cumprod(1.0 - betas)


_SCHEDULE_FUNCTIONS = {
    "beta_cdf": beta_cdf_alpha_bar,
    "vp": vp_alpha_bar,
    "linear": linear_alpha_bar,
    "cosine": cosine_alpha_bar,
}


def make_alpha_bar(name: str, n_levels: int) -> np.ndarray:
    """
    Build the ``ᾱ`` table of a named schedule.

    :param name: One of ``"beta_cdf"``, ``"vp"``, ``"linear"``, ``"cosine"``
    :param n_levels: Number of noise levels
    :return: ``ᾱ`` of shape ``(n_levels,)``, strictly inside ``(0, 1)`` and non-increasing
    """
    if name not in _SCHEDULE_FUNCTIONS:
        raise ValueError(f"Unknown noise_schedule {name!r}: expected one of {list(NOISE_SCHEDULES)}")
    min_levels = 3 if name == "beta_cdf" else 1
    if not isinstance(n_levels, int | np.integer) or isinstance(n_levels, bool) or n_levels < min_levels:
        raise ValueError(f"n_noise_levels must be an int >= {min_levels} for noise_schedule={name!r}, got {n_levels!r}")
    return _SCHEDULE_FUNCTIONS[name](int(n_levels))


class NoiseSchedule:
    """
    A table of noise levels and the perturbation kernel ``q_β(s̃′|s′) = N(√ᾱ s′, σ²(1 − ᾱ) I)``.

    :param name: Schedule name (see :func:`make_alpha_bar`)
    :param n_levels: Number of noise levels
    :param noise_scale: The scale ``σ`` of the perturbation noise (0.449 in the 2024 code, 1 for standard DDPM)
    :param device: Torch device of the table
    """

    def __init__(self, name: str, n_levels: int, noise_scale: float = 1.0, device: th.device | str = "cpu") -> None:
        if not noise_scale > 0 or not math.isfinite(noise_scale):
            raise ValueError(f"noise_scale must be a finite float > 0, got {noise_scale!r}")
        self.name = name
        self.n_levels = int(n_levels)
        self.noise_scale = float(noise_scale)
        self.alpha_bar = th.as_tensor(make_alpha_bar(name, n_levels), dtype=th.float32, device=device)

    def sample_levels(self, batch_size: int) -> th.Tensor:
        """
        Draw noise-level indices uniformly, ``k ∼ U{0, .., K − 1}``.

        :param batch_size: Number of indices
        :return: Long tensor of shape ``(batch_size,)``
        """
        return th.randint(0, self.n_levels, (batch_size,), device=self.alpha_bar.device)

    def perturb(self, x: th.Tensor, levels: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """
        Sample ``x̃ ∼ q_β(·|x)``: ``x̃ = √ᾱ x + σ √(1 − ᾱ) ε`` with ``ε ∼ N(0, I)``.

        :param x: Clean samples ``s′`` of shape ``(B, S)``
        :param levels: Noise-level indices of shape ``(B,)``
        :return: ``(x̃, ε, ᾱ)`` with ``ᾱ`` of shape ``(B, 1)``
        """
        alpha_bar = self.alpha_bar[levels].unsqueeze(-1)
        noise = th.randn_like(x)
        noisy = alpha_bar.sqrt() * x + self.noise_scale * (1.0 - alpha_bar).sqrt() * noise
        return noisy, noise, alpha_bar

    def score(self, noisy: th.Tensor, x: th.Tensor, alpha_bar: th.Tensor) -> th.Tensor:
        """
        Score of the perturbation kernel, ``∇_{x̃} log q_β(x̃|x) = −(x̃ − √ᾱ x) / (σ²(1 − ᾱ))``.

        :param noisy: Perturbed samples ``x̃``
        :param x: Clean samples ``x``
        :param alpha_bar: ``ᾱ`` of each sample, shape ``(B, 1)``
        :return: The score, same shape as ``x``
        """
        return -(noisy - alpha_bar.sqrt() * x) / (self.noise_scale**2 * (1.0 - alpha_bar))

    def __repr__(self) -> str:
        return f"NoiseSchedule(name={self.name!r}, n_levels={self.n_levels}, noise_scale={self.noise_scale})"
