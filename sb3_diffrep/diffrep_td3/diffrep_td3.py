"""DiffRepTD3: TD3 on Diffusion Spectral Representations (Diff-SR)."""

from __future__ import annotations

from typing import Any, ClassVar

import torch as th
from stable_baselines3.common.base_class import maybe_make_env
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, PyTorchObs, ReplayBufferSamples, Schedule
from stable_baselines3.common.utils import polyak_update
from stable_baselines3.td3 import TD3
from typing_extensions import Unpack

from sb3_diffrep.common.algorithm import StepInputs, frozen
from sb3_diffrep.common.settings import DiffRepKwargs, DiffRepSettings
from sb3_diffrep.common.target_critic import TargetCriticAlgorithm
from sb3_diffrep.common.validation import check_action_space
from sb3_diffrep.diffrep_td3.policies import CnnPolicy, DiffRepTD3Policy, MlpPolicy, MultiInputPolicy


class DiffRepTD3(TargetCriticAlgorithm, TD3):  # type: ignore[misc]  # critic: DiffRepCritic, not ContinuousCritic
    """
    Diffusion Spectral Representation (Diff-SR) with TD3, as the 2025 reference code (spectral-rl2 / flow-rl
    DiffSR-TD3) runs it: TD3's deterministic actor, target policy smoothing and delayed actor and target updates, with
    twin critics ``Q_k(s,a) = w_kᵀ ELU(W_k · RFF_k(ψ(s,a))) + b_k`` on the representation ψ learned exactly as in
    ``DiffRepSAC`` (denoising score matching of s′ with ``ψ(s,a)ᵀ ζ(s̃′, β)``). Per gradient step: the
    representation updates, the critic update against ``r + γ(1 − d) min_k Q̄_k(ψ̄(s′, a′))`` with
    ``a′ = clip(μ̄(s′) + clip(ε, −c, c), −1, 1)``; every ``policy_delay``-th step the actor update
    ``J(μ) = −E[Q_1(ψ(s, μ(s)))]`` (ψ and the heads frozen) and the Polyak updates of the actor, the heads and ψ̄.

    The TD3 arguments are SB3's ``TD3``'s, with its defaults (the 2025 code: ``policy_delay=1``,
    ``target_noise_clip=0.3``, exploration noise 0.2); ``variant``, ``encoder_tau``, the UCB constants, ``check_finite``
    and the Diff-SR settings (``**diffrep_kwargs``: :class:`~sb3_diffrep.common.settings.DiffRepKwargs`) are
    ``DiffRepSAC``'s, with its defaults, except the critic loss scale ``critic_loss_coef`` 1 (TD3's ``Σ_k MSE``).
    ``temperature_loss`` does not apply (no temperature). The 2025 code's representation is ``variant="spectral2025"``
    (it reads ψ̄ for all critic and actor features, ``psi_target_mode="ema"``; the actor has LayerNorm); the
    ``"neurips2024"`` variant is a SAC configuration.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }
    policy: DiffRepTD3Policy

    def __init__(
        self,
        policy: str | type[DiffRepTD3Policy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 1e-3,
        buffer_size: int = 1_000_000,
        learning_starts: int = 100,
        batch_size: int = 256,
        tau: float = 0.005,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        action_noise: ActionNoise | None = None,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        n_steps: int = 1,
        policy_delay: int = 2,
        target_policy_noise: float = 0.2,
        target_noise_clip: float = 0.5,
        variant: str | None = None,
        encoder_tau: float = 0.01,
        ucb_regularization: float = 1.0,
        ucb_momentum: float = 0.01,
        ucb_update_interval: int = 10,
        check_finite: bool = True,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
        **diffrep_kwargs: Unpack[DiffRepKwargs],
    ) -> None:
        if diffrep_kwargs.get("temperature_loss") is not None:
            raise ValueError("DiffRepTD3 does not take temperature_loss: TD3 has no temperature")
        if variant not in (None, "spectral2025"):
            raise ValueError(f"DiffRepTD3 takes variant=None or 'spectral2025' (the TD3 reference code), got {variant!r}")
        settings, policy_kwargs = DiffRepSettings.resolve(
            variant, dict(diffrep_kwargs), policy_kwargs, "DiffRepTD3", defaults=dict(critic_loss_coef=1.0)
        )
        if env is not None:  # made here (as SB3 would) for a clear error on unsupported action spaces
            env = maybe_make_env(env, verbose)
            check_action_space(env.action_space, "DiffRepTD3")
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            tau=tau,
            gamma=gamma,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            action_noise=action_noise,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            n_steps=n_steps,
            policy_delay=policy_delay,
            target_policy_noise=target_policy_noise,
            target_noise_clip=target_noise_clip,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
        )
        self.variant = variant
        self._store_target_settings(settings, check_finite, encoder_tau, ucb_regularization, ucb_momentum, ucb_update_interval)
        if _init_setup_model:
            self._setup_model()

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
        """With the actor (TD3)."""
        return self._actor_due(step)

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
