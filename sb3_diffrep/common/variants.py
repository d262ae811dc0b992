"""
Named configurations of the Diff-SR settings (``DiffRepSAC(..., variant=NAME)``), and their library defaults.

The two public Diff-SR code bases disagree on most representation settings (see docs/guide/method.md, "Reference
configurations"). Each is available as one argument, ``DiffRepSAC(..., variant=NAME)``. Anything the user passes
beats the variant: an explicit argument (``DiffRepSAC(..., variant="neurips2024", representation_updates=1)``), a
``policy_kwargs`` entry, and ``policy_kwargs["net_arch"]`` (which sets the critic heads as in SAC).

* ``"neurips2024"``: the NeurIPS 2024 MuJoCo Diff-SR-SAC code (``haotiansun14/rl-rep``,
  ``agent/diffsrsac/diffsrsac_agent.py``, ``agent/sac/actor.py``): Beta-CDF low-noise schedule (1000 levels,
  σ = 0.449), score target, bilinear score head, 4 representation updates per step at lr 3e-3, ψ 256-d, sin RFF,
  no LayerNorm, no ψ target, no reward head, 1% ε-greedy exploration; its SAC: critic loss Σ_k MSE (not SB3's
  ½ Σ_k MSE), temperature loss ``α·(−log π − H̄)`` (SB3: ``−log α·(log π + H̄)``, a gradient smaller by the
  factor α), actor ``|S|→256→ELU→256→ELU→2|A|`` with orthogonal initialisation and log σ squashed into [−5, 2] by
  a tanh rescale (SB3 clamps it to [−20, 2]).
* ``"spectral2025"``: the later DiffSR-TD3 code (``typoverflow/spectral-rl2``, ``spectralrl/algo/state/diffsr``),
  moved onto SAC: VP schedule with 50 levels, ε target, sinusoidal noise embedding (frequencies 10000^(−i/half)),
  bilinear score head, one representation update per step at lr 1e-4, reward head 0.1, Polyak ψ̄ (τ = 0.005) for
  all critic features, LayerNorm (ψ, ζ, critic heads and actor), sin+cos RFF, 512-d features, s and a embedded by
  separate ``Linear(256) → Mish → Linear(128)`` towers before ψ's MLP.

Known differences from the references (not matched, each for the reason given):

* ``"spectral2025"``: SAC instead of TD3 (DiffRepSAC is a SAC); plain MLPs with LayerNorm instead of pre-LN
  residual Mish blocks for ψ and ζ; the reference normalises observations with running mean/std of s and s′
  inside the agent — use the zoo's ``normalize: "dict(norm_obs=True, norm_reward=False)"`` (SB3's
  ``VecNormalize``), which normalises sampled s and s′ with the running statistics in the same way.
* ``"neurips2024"``: SB3's squashed Gaussian (log-probability with SB3's tanh correction) instead of
  ``torch.distributions``' ``TanhTransform``: the same density up to floating point.

Settings of the SAC loop that the reference codes also changed (warm-up, initial temperature, target update
period, batch size) are SAC arguments with SB3 defaults, not part of a variant; they are listed in
:data:`REFERENCE_SAC_KWARGS`. The shipped MuJoCo zoo entries used the 2024 code's loop in 0.1; since 0.2 they take
rl_zoo3's SAC loop, which did better at 50K steps (docs/results/standard.md); the benchmark's paper profile
keeps the 2024 loop.
"""

from __future__ import annotations

from typing import Any

from torch import nn

VARIANTS: dict[str, dict[str, dict[str, Any]]] = {
    "neurips2024": dict(
        algorithm=dict(
            representation_updates=4,
            representation_interval=1,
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
            critic_loss_coef=1.0,
            temperature_loss="alpha",
        ),
        policy=dict(
            net_arch=[256, 256],
            activation_fn=nn.ELU,
            actor_log_std_bounds=(-5.0, 2.0),
            actor_ortho_init=True,
            psi_dim=256,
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
            representation_updates=1,
            representation_interval=1,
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
            critic_loss_coef=0.5,
            temperature_loss="log_alpha",
        ),
        policy=dict(
            net_arch=[512, 512, 512],
            actor_layer_norm=True,
            psi_dim=512,
            psi_input_embedding=128,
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
#: configuration with five changes, each chosen by measurement (docs/guide/method.md, "Library defaults"): one representation
#: update per step at lr 3e-4 (instead of 4 at 3e-3) and the 2025 code's reward head (0.1), on Pendulum-v1; no
#: ε-greedy; SB3's SAC losses (½ Σ MSE critic loss, log-α temperature loss) and SB3's actor. The policy's defaults
#: add the sixth change, the energy score head (``score_model="energy"``: 2× cheaper per gradient step on
#: HalfCheetah-v5, same sample efficiency on the quick profile). ``psi_tau=None`` means "the same as ``tau``".
#: ``representation_pretrain_steps`` (0: none) is in no reference code.
LIBRARY_DEFAULTS: dict[str, Any] = {
    **VARIANTS["neurips2024"]["algorithm"],
    "representation_updates": 1,
    "representation_lr": 3e-4,
    "representation_pretrain_steps": 0,
    "reward_coef": 0.1,
    "exploration_epsilon": 0.0,
    "critic_loss_coef": 0.5,
    "temperature_loss": "log_alpha",
}

#: SAC-loop settings of each reference code (pass them as ``DiffRepSAC`` arguments or in the zoo YAML). The 2025
#: code warms up for 10 000 frames at action repeat 2, i.e. 5 000 agent steps.
REFERENCE_SAC_KWARGS: dict[str, dict[str, Any]] = {
    "neurips2024": dict(learning_starts=25_000, ent_coef="auto_0.1", target_update_interval=2, batch_size=256, gamma=0.99),
    "spectral2025": dict(learning_starts=5_000, batch_size=512, gamma=0.99, tau=0.005),
}
