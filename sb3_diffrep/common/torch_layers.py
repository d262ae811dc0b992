"""Small torch layers shared by the Diff-SR policies."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch as th
from stable_baselines3.common.torch_layers import create_mlp
from torch import nn


class TanhRescale(nn.Module):
    """
    Squash into ``[low, high]`` smoothly: ``low + (high − low)·(tanh(x) + 1)/2`` (the log-std bound of the 2024
    Diff-SR-SAC actor, where SB3 clamps).

    :param low: Lower bound
    :param high: Upper bound (``> low``)
    """

    def __init__(self, low: float, high: float) -> None:
        super().__init__()
        if not low < high:
            raise ValueError(f"TanhRescale needs low < high, got ({low!r}, {high!r})")
        self.low, self.high = float(low), float(high)

    def forward(self, x: th.Tensor) -> th.Tensor:
        return self.low + 0.5 * (self.high - self.low) * (th.tanh(x) + 1.0)

    def extra_repr(self) -> str:
        return f"low={self.low}, high={self.high}"


def layer_norm_mlp(
    input_dim: int, output_dim: int, net_arch: list[int], activation_fn: type[nn.Module], squash_output: bool = False
) -> nn.Sequential:
    """SB3's ``create_mlp`` with LayerNorm after each hidden linear layer (the 2025 code's actors); ``output_dim`` -1: none."""
    return nn.Sequential(
        *create_mlp(input_dim, output_dim, net_arch, activation_fn, squash_output, post_linear_modules=[nn.LayerNorm])
    )


def orthogonal_init(module: nn.Module) -> None:
    """For ``module.apply``: orthogonal weights (gain 1) and zero biases for every ``nn.Linear``."""
    if isinstance(module, nn.Linear):
        nn.init.orthogonal_(module.weight)
        if module.bias is not None:
            nn.init.zeros_(module.bias)


@contextmanager
def evaluation_mode(module: nn.Module) -> Iterator[None]:
    """
    Put ``module`` and all its submodules in evaluation mode (normalisation layers use, and do not update, their
    running statistics) and restore each one's own mode afterwards: a policy may hold layers in another mode than
    itself (CrossQ's critic sets its batch-normalisation layers apart).
    """
    modes = [(submodule, submodule.training) for submodule in module.modules()]
    module.train(False)
    try:
        yield
    finally:
        for submodule, mode in modes:
            submodule.training = mode
