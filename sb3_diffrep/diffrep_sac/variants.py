"""
Named configurations of DiffRepSAC.

The two public Diff-SR code bases disagree on most representation settings (see the README, "Reference
configurations"). Each is available as one argument, ``DiffRepSAC(..., variant=NAME)``; any single setting can
still be overridden by passing it explicitly (``DiffRepSAC(..., variant="neurips2024", feature_updates=1)``, or a
``policy_kwargs`` entry).

* ``"neurips2024"``: the NeurIPS 2024 MuJoCo Diff-SR-SAC code (``haotiansun14/rl-rep``,
  ``agent/diffsrsac/diffsrsac_agent.py``): Beta-CDF low-noise schedule (1000 levels, σ = 0.449), score target,
  4 representation updates per step at lr 3e-3, ψ 256-d, sin RFF, no LayerNorm, no ψ target, no reward head,
  1% ε-greedy exploration, ELU actor.
* ``"spectral2025"``: the later DiffSR-TD3 code (``typoverflow/spectral-rl2``, ``spectralrl/algo/state/diffsr``),
  moved onto SAC: VP schedule with 50 levels, ε target, sinusoidal noise embedding, one representation update per
  step at lr 1e-4, reward head 0.1, Polyak ψ̄ (τ = 0.005) for all critic features, LayerNorm, sin+cos RFF, 512-d
  features. Known differences: SAC instead of TD3, and plain MLPs (with LayerNorm) instead of pre-LN residual
  Mish blocks for ψ and ζ.

Settings of the SAC loop that the reference codes also changed (warm-up, initial temperature, target update
period, batch size) are not part of a variant, because they are SAC arguments with SB3 defaults; they are listed
in :data:`REFERENCE_SAC_KWARGS` and used by the shipped zoo hyperparameters.
"""

from __future__ import annotations

from typing import Any

from torch import nn

VARIANTS: dict[str, dict[str, dict[str, Any]]] = {
    "neurips2024": dict(
        algorithm=dict(
            feature_updates=4,
            representation_lr=3e-3,
            noise_schedule="beta_cdf",
            n_noise_levels=1000,
            noise_scale=0.449,
            score_target="score",
            reward_coef=0.0,
            ortho_coef=0.0,
            psi_target_mode="online",
            psi_tau=None,
            critic_trains_psi=False,
            exploration_epsilon=0.01,
            ucb_coef=0.0,
        ),
        policy=dict(
            net_arch=[256, 256],
            activation_fn=nn.ELU,
            feature_dim=256,
            psi_net_arch=[256],
            score_net_arch=[512],
            critic_net_arch=[256],
            rff_dim=256,
            rff_kind="sin",
            layer_norm=False,
            representation_activation_fn=nn.ELU,
            score_model="bilinear",
            noise_embedding="alpha_bar",
        ),
    ),
    "spectral2025": dict(
        algorithm=dict(
            feature_updates=1,
            representation_lr=1e-4,
            noise_schedule="vp",
            n_noise_levels=50,
            noise_scale=1.0,
            score_target="epsilon",
            reward_coef=0.1,
            ortho_coef=0.0,
            psi_target_mode="ema",
            psi_tau=0.005,
            critic_trains_psi=False,
            exploration_epsilon=0.0,
            ucb_coef=0.0,
        ),
        policy=dict(
            net_arch=[512, 512, 512],
            feature_dim=512,
            psi_net_arch=[512, 512, 512],
            score_net_arch=[512, 512, 512],
            critic_net_arch=[512],
            rff_dim=512,
            rff_kind="sincos",
            layer_norm=True,
            representation_activation_fn=nn.Mish,
            score_model="bilinear",
            noise_embedding="sinusoidal",
            noise_embedding_dim=128,
        ),
    ),
}

#: Diff-SR arguments of ``DiffRepSAC`` and their library defaults (``variant=None``): the 2024 MuJoCo
#: configuration, except for one representation update per step at lr 3e-4 (instead of 4 at 3e-3), the 2025
#: code's reward head (0.1), chosen by measurement on Pendulum-v1 (README, "Library defaults"), and no ε-greedy.
#: ``psi_tau=None`` means "the same as ``tau``".
LIBRARY_DEFAULTS: dict[str, Any] = {
    **VARIANTS["neurips2024"]["algorithm"],
    "feature_updates": 1,
    "representation_lr": 3e-4,
    "reward_coef": 0.1,
    "exploration_epsilon": 0.0,
}

#: SAC-loop settings of each reference code (pass them as ``DiffRepSAC`` arguments or in the zoo YAML).
REFERENCE_SAC_KWARGS: dict[str, dict[str, Any]] = {
    "neurips2024": dict(learning_starts=25_000, ent_coef="auto_0.1", target_update_interval=2, batch_size=256, gamma=0.99),
    "spectral2025": dict(learning_starts=20_000, batch_size=512, gamma=0.99, tau=0.005),
}


def resolve_variant(
    variant: str | None, explicit: dict[str, Any], policy_kwargs: dict[str, Any] | None
) -> tuple[dict[str, Any], dict[str, Any]]:
    """
    Merge explicit arguments over a variant over the library defaults.

    :param variant: ``None`` (library defaults) or a key of :data:`VARIANTS`
    :param explicit: Diff-SR arguments as passed (``None`` = not set)
    :param policy_kwargs: ``policy_kwargs`` as passed
    :return: ``(algorithm_kwargs, policy_kwargs)``, fully resolved
    """
    if variant is not None and variant not in VARIANTS:
        raise ValueError(f"Unknown variant {variant!r}: expected None or one of {list(VARIANTS)}")
    preset = VARIANTS[variant] if variant is not None else {"algorithm": {}, "policy": {}}
    algorithm_kwargs = {**LIBRARY_DEFAULTS, **preset["algorithm"]}
    algorithm_kwargs.update({key: value for key, value in explicit.items() if value is not None})
    resolved_policy_kwargs = {**preset["policy"], **(policy_kwargs or {})}
    return algorithm_kwargs, resolved_policy_kwargs
