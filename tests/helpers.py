"""Helpers shared by the test modules (``from tests.helpers import tiny_kwargs``): tiny networks, flattening."""

from typing import Any

#: Tiny networks so that a few hundred steps take seconds on 2 CPU cores.
TINY_POLICY_KWARGS: dict[str, Any] = dict(
    net_arch=[32], psi_dim=16, psi_net_arch=[32], score_net_arch=[32], critic_net_arch=[32], rff_dim=16
)
TINY: dict[str, Any] = dict(learning_starts=100, batch_size=32, feature_updates=2, n_noise_levels=100)


def tiny_kwargs(**overrides: Any) -> dict[str, Any]:
    """DiffRepSAC keyword arguments with tiny networks; ``policy_kwargs`` entries are merged, not replaced."""
    kwargs: dict[str, Any] = {**TINY, "policy_kwargs": dict(TINY_POLICY_KWARGS)}
    kwargs["policy_kwargs"].update(overrides.pop("policy_kwargs", {}))
    kwargs.update(overrides)
    return kwargs


def flatten(obj: Any, prefix: str = "") -> dict[str, Any]:
    """Flatten nested dicts/lists (``get_parameters()``, optimizer state dicts) into ``{"a.b.0.": leaf}``."""
    if isinstance(obj, dict):
        return {key: leaf for name, value in obj.items() for key, leaf in flatten(value, f"{prefix}{name}.").items()}
    if isinstance(obj, list | tuple):
        return {key: leaf for i, value in enumerate(obj) for key, leaf in flatten(value, f"{prefix}{i}.").items()}
    return {prefix: obj}
