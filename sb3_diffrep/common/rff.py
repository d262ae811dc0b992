"""
Random-Fourier-feature (RFF) heads on ψ(s, a): the spectral features φ and the linear Q (or reward) head.

From the EBM view of the transition, ``P(s′|s,a) ∝ exp(ψ(s,a)ᵀ ν(s′))``, Bochner's theorem gives the spectral
factorisation ``P = ⟨φ_ω(s,a), μ_ω(s′)⟩`` with ``φ_ω ∝ [cos ωᵀψ, sin ωᵀψ]`` (paper Sec. 3.1). Every ``Q^π`` is
then linear in ``φ``. As in both reference codes, the frequencies ``Ω`` are a *learnable* linear layer, and a
hidden layer ``ELU(W · RFF(ψ))`` absorbs the intractable normalisation ``exp(‖ψ‖²/2)/Z(s,a)``:

    φ(s,a) = ELU(W · RFF(ψ(s,a))),    Q(s,a) = wᵀ φ(s,a) + c.

:class:`RFFHead` is that head (DiffRepSAC); :class:`PreNormRFFHead` is CrossQ's batch-renormalised MLP on the same
RFF layer (DiffRepCrossQ).
"""

from __future__ import annotations

from collections.abc import Callable

import torch as th
from stable_baselines3.common.torch_layers import create_mlp
from torch import nn

RFF_KINDS = ("sin", "sincos")


class RandomFourierFeatures(nn.Module):
    """
    Learnable frequency layer: ``sin(Ωx + b)`` (2024 code) or ``[sin(Ωx + b), cos(Ωx + b)]`` (2025 code).

    :param input_dim: Dimension of the input (``psi_dim``, the dimension of ψ)
    :param n_frequencies: Number of frequencies (rows of ``Ω``)
    :param kind: ``"sin"`` or ``"sincos"``
    """

    def __init__(self, input_dim: int, n_frequencies: int, kind: str = "sin") -> None:
        super().__init__()
        if kind not in RFF_KINDS:
            raise ValueError(f"Unknown rff_kind {kind!r}: expected one of {list(RFF_KINDS)}")
        self.kind = kind
        self.frequencies = nn.Linear(input_dim, n_frequencies)
        self.output_dim = n_frequencies * (2 if kind == "sincos" else 1)

    def forward(self, x: th.Tensor) -> th.Tensor:
        projection = self.frequencies(x)
        if self.kind == "sincos":
            return th.cat([th.sin(projection), th.cos(projection)], dim=-1)
        return th.sin(projection)


class RFFHead(nn.Module):
    """
    ``[LayerNorm] → RFF → (Linear → [LayerNorm] → ELU) × len(net_arch) → Linear(1)``; with no hidden layer
    (``net_arch=[]``) the head is linear on the random Fourier features themselves, ``Q = wᵀ RFF(ψ) + c`` (the
    paper's linear Q without the layer that absorbs the normalisation).

    Used for the Q heads of the critic (one per ``n_critics``) and for the optional reward head.

    :param input_dim: Dimension of ψ
    :param n_frequencies: Number of RFF frequencies
    :param net_arch: Widths of the hidden layers between the RFF layer and the linear output (may be empty)
    :param kind: ``"sin"`` or ``"sincos"``
    :param layer_norm: Whether to normalise ψ before the RFF layer and each hidden pre-activation
    :param activation_fn: Activation of the hidden layers (ELU in both reference codes)
    """

    def __init__(
        self,
        input_dim: int,
        n_frequencies: int,
        net_arch: list[int],
        kind: str = "sin",
        layer_norm: bool = False,
        activation_fn: type[nn.Module] = nn.ELU,
    ) -> None:
        super().__init__()
        self.input_norm: nn.Module = nn.LayerNorm(input_dim) if layer_norm else nn.Identity()
        self.rff = RandomFourierFeatures(input_dim, n_frequencies, kind)
        layers = create_mlp(
            self.rff.output_dim, -1, net_arch, activation_fn, post_linear_modules=[nn.LayerNorm] if layer_norm else None
        )
        # The last hidden layer is kept apart from its activation so that the (pre-activation) features can be
        # regularised; see ``features``. Without hidden layers φ is the RFF output.
        self.hidden = nn.Sequential(*layers[:-1])
        self.activation: nn.Module = activation_fn() if net_arch else nn.Identity()
        self.features_dim = net_arch[-1] if net_arch else self.rff.output_dim
        self.output = nn.Linear(self.features_dim, 1)

    def features(self, psi: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """
        :param psi: ψ(s, a), shape ``(B, d)``
        :return: ``(φ, x)``: the spectral features ``φ = ELU(x)`` and their pre-activation ``x``,
            both of shape ``(B, features_dim)``
        """
        pre_activation = self.hidden(self.rff(self.input_norm(psi)))
        return self.activation(pre_activation), pre_activation

    def forward(self, psi: th.Tensor) -> th.Tensor:
        phi, _ = self.features(psi)
        return self.output(phi)


class PreNormRFFHead(nn.Module):
    """
    CrossQ's critic MLP on the RFF features of ψ: ``RFF → (norm → Linear → act) × len(net_arch) → norm → Linear(1)``,
    a normalisation layer before every linear layer, as sb3-contrib's ``CrossQCritic`` places its ``BatchRenorm1d``
    (``create_mlp(..., pre_linear_modules=[BatchRenorm1d])``). ``φ(s,a)`` is the output of the last activation and
    ``Q = wᵀ norm(φ) + c``.

    :param input_dim: Dimension of ψ
    :param n_frequencies: Number of RFF frequencies
    :param net_arch: Widths of the hidden layers between the RFF layer and the output (may be empty: ``norm →
        Linear(1)`` on the RFF features)
    :param norm_layer: Builds the normalisation layer of a width (e.g. ``partial(BatchRenorm1d, momentum=0.01)``)
    :param kind: ``"sin"`` or ``"sincos"``
    :param activation_fn: Activation of the hidden layers (ReLU, as CrossQ)
    """

    def __init__(
        self,
        input_dim: int,
        n_frequencies: int,
        net_arch: list[int],
        norm_layer: Callable[[int], nn.Module],
        kind: str = "sin",
        activation_fn: type[nn.Module] = nn.ReLU,
    ) -> None:
        super().__init__()
        self.rff = RandomFourierFeatures(input_dim, n_frequencies, kind)
        # create_mlp calls each pre-linear module with the width it normalises (norm_layer is such a callable).
        layers = create_mlp(self.rff.output_dim, 1, net_arch, activation_fn, pre_linear_modules=[norm_layer])  # type: ignore[list-item]
        self.hidden = nn.Sequential(*layers[: 3 * len(net_arch)])  # (norm → Linear → act) per hidden layer
        self.output = nn.Sequential(*layers[3 * len(net_arch) :])  # norm → Linear(1)
        self.features_dim = net_arch[-1] if net_arch else self.rff.output_dim

    def features(self, psi: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """
        :param psi: ψ(s, a), shape ``(B, d)``
        :return: ``(φ, x)`` as :meth:`RFFHead.features`: the last hidden layer's output ``φ = act(x)`` (Q is affine
            in φ in evaluation mode, where the normalisation layers use their running statistics) and its
            pre-activation ``x``, both of shape ``(B, features_dim)``
        """
        if len(self.hidden) == 0:  # no hidden layer: φ is the RFF output
            features = self.rff(psi)
            return features, features
        pre_activation = self.hidden[:-1](self.rff(psi))
        return self.hidden[-1](pre_activation), pre_activation

    def forward(self, psi: th.Tensor) -> th.Tensor:
        return self.output(self.hidden(self.rff(psi)))
