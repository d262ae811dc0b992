"""
Losses of the Diff-SR representation: denoising score matching of the next state and the optional
orthonormality regulariser of the spectral features.
"""

from __future__ import annotations

import torch as th

SCORE_TARGETS = ("score", "epsilon")


def denoising_score_matching_loss(
    prediction: th.Tensor,
    noise: th.Tensor,
    alpha_bar: th.Tensor,
    noise_scale: float,
    target: str = "score",
) -> th.Tensor:
    """
    Denoising score matching (paper Sec. 3.2) of the factorised score ``h = ψ(s,a)ᵀ ζ(s̃′, β)``, with
    ``s̃′ = √ᾱ s′ + σ √(1 − ᾱ) ε``. Summed over state dimensions, averaged over the batch.

    * ``target="score"`` (2024 MuJoCo code): ``h`` regresses ``σ · ∇_{s̃′} log q_β(s̃′|s′) = −ε / √(1 − ᾱ)``
      with the per-level weight ``σ²(1 − ᾱ)²`` of the reference, i.e.
      ``L = E ‖σ (1 − ᾱ) h + σ √(1 − ᾱ) ε‖²`` (the reference's ``‖(1 − ᾱ) σ h − (−(s̃′ − √ᾱ s′))‖²``).
    * ``target="epsilon"`` (2025 code, DDPM's ε-prediction): ``L = E ‖h − ε‖²``, so that
      ``h ≈ −σ √(1 − ᾱ) · score``.

    The two are the same objective up to a per-level weight and a per-level rescaling of ``h``
    (Tweedie's formula links score, ε and x₀ predictions).

    :param prediction: ``h``, shape ``(B, |S|)``
    :param noise: The ε used in the perturbation, shape ``(B, |S|)``
    :param alpha_bar: ``ᾱ`` of each sample, shape ``(B, 1)``
    :param noise_scale: ``σ``
    :param target: ``"score"`` or ``"epsilon"``
    :return: Scalar loss
    """
    if target == "epsilon":
        residual = prediction - noise
    elif target == "score":
        one_minus = 1.0 - alpha_bar
        residual = noise_scale * one_minus * prediction + noise_scale * one_minus.sqrt() * noise
    else:
        raise ValueError(f"Unknown score_target {target!r}: expected one of {list(SCORE_TARGETS)}")
    return residual.pow(2).sum(dim=-1).mean()


def score_from_prediction(prediction: th.Tensor, alpha_bar: th.Tensor, noise_scale: float, target: str = "score") -> th.Tensor:
    """
    Convert the head output ``h`` back to the score ``∇_{s̃′} log P_β(s̃′|s,a)`` it estimates.

    :param prediction: ``h``, shape ``(B, |S|)``
    :param alpha_bar: ``ᾱ`` of each sample, shape ``(B, 1)``
    :param noise_scale: ``σ``
    :param target: The ``score_target`` the head was trained with
    :return: The score estimate
    """
    if target == "score":
        return prediction / noise_scale
    if target == "epsilon":
        return -prediction / (noise_scale * (1.0 - alpha_bar).sqrt())
    raise ValueError(f"Unknown score_target {target!r}: expected one of {list(SCORE_TARGETS)}")


def orthonormality_regularizer(features: th.Tensor) -> th.Tensor:
    """
    Unbiased estimate (up to a constant) of ``‖E[x xᵀ] − I/d‖²_F`` for features ``x ∈ R^d`` (2024 code's
    ``get_reg_term``, paper Sec. 3.3 "orthonormal features"), on a batch ``X`` of ``n`` rows:

        R(X) = (1/(n(n−1))) Σ_{i≠j} (x_iᵀ x_j)² − (2/d)(1/n) Σ_i ‖x_i‖² + 1/d.

    The diagonal ``E‖x‖⁴`` term is omitted so the estimate does not depend on the fourth moment.

    :param features: ``X``, shape ``(n, d)`` with ``n >= 2``
    :return: Scalar regulariser
    """
    n, d = features.shape
    if n < 2:
        raise ValueError(f"orthonormality_regularizer needs a batch of at least 2 rows, got {n}")
    gram = features @ features.T
    squared_norms = th.diagonal(gram)
    off_diagonal = (gram.pow(2).sum() - squared_norms.pow(2).sum()) / (n * (n - 1))
    return off_diagonal - 2.0 / d * squared_norms.mean() + 1.0 / d
