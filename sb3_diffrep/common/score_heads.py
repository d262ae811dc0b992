"""
Factorised score heads of Diff-SR: ``∇_{s̃′} log P_β(s̃′|s,a) ≈ ψ(s,a)ᵀ ζ(s̃′, β)``.

Under the EBM ``P_β(s̃′|s,a) ∝ exp(ψ(s,a)ᵀ ν(s̃′, β))``, the score is ``ψᵀ ζ`` with ``ζ := ∂ν/∂s̃′ ∈ R^{d×|S|}``
(paper Sec. 3.2); the partition function does not depend on ``s̃′`` and drops out. Two realisations:

* :class:`BilinearScoreHead`: ζ is a network with ``d × |S|`` outputs (all reference codes).
* :class:`EnergyScoreHead`: ν is a network with ``d`` outputs and ``ζ = ∇ν`` by automatic differentiation, which
  is literally the paper's EBM; much cheaper when ``|S|`` is large, but a different (constrained) function class.

ψ never sees the noise level; ζ (or ν) receives the perturbed next state and an embedding of the noise level.
"""

from __future__ import annotations

import math

import torch as th
from stable_baselines3.common.torch_layers import create_mlp
from torch import nn

SCORE_MODELS = ("bilinear", "energy")
NOISE_EMBEDDINGS = ("alpha_bar", "sinusoidal")


class NoiseEmbedding(nn.Module):
    """
    Embedding of the noise level fed to ζ / ν.

    * ``"alpha_bar"``: the raw ``ᾱ`` as one float (2024 code).
    * ``"sinusoidal"``: transformer-style sinusoidal embedding of the integer level followed by
      ``Linear → Mish → Linear`` (2025 code).

    :param kind: ``"alpha_bar"`` or ``"sinusoidal"``
    :param embedding_dim: Output dimension of the sinusoidal embedding (ignored for ``"alpha_bar"``)
    """

    def __init__(self, kind: str = "alpha_bar", embedding_dim: int = 32) -> None:
        super().__init__()
        if kind not in NOISE_EMBEDDINGS:
            raise ValueError(f"Unknown noise_embedding {kind!r}: expected one of {list(NOISE_EMBEDDINGS)}")
        self.kind = kind
        if kind == "alpha_bar":
            self.output_dim = 1
            self.mlp: nn.Module = nn.Identity()
        else:
            if embedding_dim < 2 or embedding_dim % 2 != 0:
                raise ValueError(f"noise_embedding_dim must be an even int >= 2, got {embedding_dim!r}")
            self.output_dim = embedding_dim
            half = embedding_dim // 2
            # 10000^(−i/half), i = 0 .. half − 1, as in the 2025 code (DDPM's embedding divides by half − 1)
            frequencies = th.exp(-math.log(10_000.0) * th.arange(half, dtype=th.float32) / half)
            self.register_buffer("frequencies", frequencies, persistent=False)
            self.mlp = nn.Sequential(*create_mlp(embedding_dim, embedding_dim, [2 * embedding_dim], nn.Mish))

    def forward(self, levels: th.Tensor, alpha_bar: th.Tensor) -> th.Tensor:
        """
        :param levels: Integer noise levels, shape ``(B,)``
        :param alpha_bar: ``ᾱ`` of each level, shape ``(B, 1)``
        :return: Embedding of shape ``(B, output_dim)``
        """
        if self.kind == "alpha_bar":
            return alpha_bar
        angles = levels.float().unsqueeze(-1) * self.frequencies  # type: ignore[operator]
        return self.mlp(th.cat([th.sin(angles), th.cos(angles)], dim=-1))


class ScoreHead(nn.Module):
    """
    Base class: maps ``(ψ(s,a), s̃′, β)`` to the factorised score ``h = ψᵀ ζ(s̃′, β)`` of shape ``(B, |S|)``.

    :param state_dim: Dimension ``|S|`` of the diffusion target (the flattened next observation)
    :param psi_dim: Dimension ``d`` of ψ
    :param net_arch: Hidden layer widths of ζ / ν
    :param activation_fn: Activation of ζ / ν (smooth activations are needed for the energy head)
    :param noise_embedding: ``"alpha_bar"`` or ``"sinusoidal"``
    :param noise_embedding_dim: Dimension of the sinusoidal embedding
    :param layer_norm: Whether to add LayerNorm after each hidden linear layer
    """

    def __init__(
        self,
        state_dim: int,
        psi_dim: int,
        net_arch: list[int],
        activation_fn: type[nn.Module] = nn.ELU,
        noise_embedding: str = "alpha_bar",
        noise_embedding_dim: int = 32,
        layer_norm: bool = False,
    ) -> None:
        super().__init__()
        self.state_dim = state_dim
        self.psi_dim = psi_dim
        self.noise_embedding = NoiseEmbedding(noise_embedding, noise_embedding_dim)
        self.net = nn.Sequential(
            *create_mlp(
                state_dim + self.noise_embedding.output_dim,
                self._output_dim(),
                net_arch,
                activation_fn,
                post_linear_modules=[nn.LayerNorm] if layer_norm else None,
            )
        )

    def _output_dim(self) -> int:
        raise NotImplementedError

    def forward(self, psi: th.Tensor, noisy: th.Tensor, levels: th.Tensor, alpha_bar: th.Tensor) -> th.Tensor:
        """
        :param psi: ψ(s, a), shape ``(B, d)``
        :param noisy: Perturbed next state ``s̃′``, shape ``(B, |S|)``
        :param levels: Integer noise levels, shape ``(B,)``
        :param alpha_bar: ``ᾱ`` of each level, shape ``(B, 1)``
        :return: ``h = ψᵀ ζ(s̃′, β)``, shape ``(B, |S|)``
        """
        raise NotImplementedError


class BilinearScoreHead(ScoreHead):
    """ζ(s̃′, β) ∈ R^{d×|S|} as a network output; ``h = bmm(ψ[B,1,d], ζ[B,d,|S|])``."""

    def _output_dim(self) -> int:
        return self.psi_dim * self.state_dim

    def forward(self, psi: th.Tensor, noisy: th.Tensor, levels: th.Tensor, alpha_bar: th.Tensor) -> th.Tensor:
        zeta = self.net(th.cat([noisy, self.noise_embedding(levels, alpha_bar)], dim=-1))
        zeta = zeta.view(-1, self.psi_dim, self.state_dim)
        return th.bmm(psi.unsqueeze(1), zeta).squeeze(1)


class EnergyScoreHead(ScoreHead):
    """
    ν(s̃′, β) ∈ R^d; energy ``E = ψᵀ ν`` and ``h = ∂E/∂s̃′ = ψᵀ ∇ν`` by autograd (double backward in training).
    """

    def _output_dim(self) -> int:
        return self.psi_dim

    def forward(self, psi: th.Tensor, noisy: th.Tensor, levels: th.Tensor, alpha_bar: th.Tensor) -> th.Tensor:
        create_graph = th.is_grad_enabled()
        with th.enable_grad():
            if not noisy.requires_grad:
                noisy = noisy.detach().requires_grad_(True)
            nu = self.net(th.cat([noisy, self.noise_embedding(levels, alpha_bar)], dim=-1))
            energy = (psi * nu).sum()
            (score,) = th.autograd.grad(energy, noisy, create_graph=create_graph)
        return score


def make_score_head(score_model: str, **kwargs) -> ScoreHead:
    """
    :param score_model: ``"bilinear"`` or ``"energy"``
    :param kwargs: Arguments of :class:`ScoreHead`
    :return: The score head
    """
    if score_model == "bilinear":
        return BilinearScoreHead(**kwargs)
    if score_model == "energy":
        return EnergyScoreHead(**kwargs)
    raise ValueError(f"Unknown score_model {score_model!r}: expected one of {list(SCORE_MODELS)}")
