"""DiffRepTD3: TD3 on Diffusion Spectral Representations (Diff-SR)."""

from __future__ import annotations

from typing import Any, ClassVar

import torch as th
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import PyTorchObs, ReplayBufferSamples
from stable_baselines3.common.utils import polyak_update
from stable_baselines3.td3 import TD3

from sb3_diffrep.common.algorithm import StepInputs, frozen
from sb3_diffrep.common.target_critic import TargetCriticAlgorithm
from sb3_diffrep.diffrep_td3.policies import CnnPolicy, DiffRepTD3Policy, MlpPolicy, MultiInputPolicy


class DiffRepTD3(TargetCriticAlgorithm, TD3):  # type: ignore[misc]  # critic: DiffRepCritic, not ContinuousCritic
    """
    Diffusion Spectral Representation (Diff-SR) with TD3, as the 2025 reference code (spectral-rl2 / flow-rl
    DiffSR-TD3) runs it: TD3's deterministic actor, target policy smoothing and delayed actor and target updates, with
    twin critics ``Q_k(s,a) = w_kᵀ ELU(W_k · RFF_k(ψ(s,a))) + b_k`` on ψ learned exactly as in ``DiffRepSAC``. Per
    gradient step: the representation updates, the critic update against ``r + γ(1 − d) min_k Q̄_k(ψ̄(s′, a′))`` with
    ``a′ = clip(μ̄(s′) + clip(ε, −c, c), −1, 1)``; every ``policy_delay``-th step the actor update
    ``J(μ) = −E[Q_1(ψ(s, μ(s)))]`` (ψ and the heads frozen) and the Polyak updates of the actor, the heads and ψ̄.

    The arguments are SB3's ``TD3``'s with its defaults (the 2025 code: ``policy_delay=1``, ``target_noise_clip=0.3``,
    exploration noise 0.2) and ``DiffRepSAC``'s Diff-SR arguments with its defaults (taken by
    :class:`~sb3_diffrep.common.target_critic.TargetCriticAlgorithm`), except ``critic_loss_coef`` 1 (TD3's
    ``Σ_k MSE``); ``temperature_loss`` does not apply. The 2025 code is ``variant="spectral2025"`` (ψ̄ for all critic
    and actor features, ``psi_target_mode="ema"``; LayerNorm in the actor); ``"neurips2024"`` is a SAC configuration.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }
    policy: DiffRepTD3Policy
    setting_defaults: ClassVar[dict[str, Any]] = {"critic_loss_coef": 1.0}
    variants: ClassVar[tuple[str | None, ...]] = (None, "spectral2025")
    unsupported_settings: ClassVar[dict[str, tuple[Any, str]]] = {"temperature_loss": (None, "TD3 has no temperature")}

    def _next_actions(self, replay_data: ReplayBufferSamples, step: int) -> tuple[th.Tensor, th.Tensor | None]:
        """Target policy smoothing: ``a′ = clip(μ̄(s′) + clip(ε, −c, c), −1, 1)`` with ``ε ~ N(0, σ²)``; no log π."""
        with th.no_grad():
            smoothing = th.randn_like(replay_data.actions).mul_(self.target_policy_noise)
            smoothing = smoothing.clamp_(-self.target_noise_clip, self.target_noise_clip)
            return (self.actor_target(replay_data.next_observations) + smoothing).clamp(-1, 1), None

    def _actor_due(self, step: int) -> bool:
        """Every ``policy_delay``-th gradient step of the run (TD3's count: its ``_n_updates`` after the increment)."""
        return (step + 1) % self.policy_delay == 0

    def _targets_due(self, step: int) -> bool:
        return self._actor_due(step)  # with the actor (TD3)

    def _actor_step(self, observations: PyTorchObs, inputs: StepInputs, logs: dict[str, list[float]], step: int) -> None:
        """``J(μ) = −E[Q_1(s, μ(s))]`` through ψ, frozen with the heads for this backward pass (only the actor steps)."""
        with frozen([self.critic, self.critic.psi]):
            q_values = self.critic.q1_forward(observations, self.actor(observations))
        self._apply_actor_loss(-q_values.mean(), logs, step)

    def _update_targets(self) -> None:
        """The critic side's Polyak updates (``TargetCriticAlgorithm``) and the actor's target (``tau``)."""
        super()._update_targets()
        polyak_update(self.actor.parameters(), self.actor_target.parameters(), self.tau)
        polyak_update(self.actor_batch_norm_stats, self.actor_batch_norm_stats_target, 1.0)
