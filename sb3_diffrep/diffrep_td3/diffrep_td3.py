"""DiffRepTD3: TD3 on Diffusion Spectral Representations (Diff-SR)."""

from __future__ import annotations

from typing import Any, ClassVar

import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, PyTorchObs, ReplayBufferSamples, Schedule
from stable_baselines3.common.utils import polyak_update
from stable_baselines3.td3 import TD3
from typing_extensions import Unpack

from sb3_diffrep.common.algorithm import StepInputs, frozen
from sb3_diffrep.common.settings import DiffRepKwargs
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

    The arguments are SB3's ``TD3``'s, with its defaults and positions (the 2025 code: ``policy_delay=1``,
    ``target_noise_clip=0.3``, exploration noise 0.2), then ``DiffRepSAC``'s Diff-SR arguments by keyword, with its
    defaults except ``critic_loss_coef`` 1 (TD3's ``Σ_k MSE``); ``temperature_loss`` does not apply. The 2025 code is
    ``variant="spectral2025"`` (ψ̄ for all critic and actor features, ``psi_target_mode="ema"``; LayerNorm in the
    actor); ``"neurips2024"`` is a SAC configuration.

    Paper: Shribak, Gao, Li, Xiao, Dai, "Diffusion Spectral Representation for Reinforcement Learning",
    NeurIPS 2024, https://arxiv.org/abs/2406.16121; TD3: Fujimoto, van Hoof, Meger, https://arxiv.org/abs/1802.09477.
    Reference code: https://github.com/typoverflow/spectral-rl2 (DiffSR-TD3, 2025).

    :param policy: The policy model to use: ``"MlpPolicy"`` (vector, ``Discrete``, ``MultiDiscrete`` or
        ``MultiBinary`` observations), ``"CnnPolicy"`` (images), ``"MultiInputPolicy"`` (``Dict`` observations,
        e.g. goal-conditioned with ``HerReplayBuffer``) or a ``DiffRepTD3Policy`` subclass
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param learning_rate: Learning rate of the actor and the critic heads (float or schedule)
    :param buffer_size: Size of the replay buffer
    :param learning_starts: How many steps of the model to collect transitions for before learning starts
    :param batch_size: Minibatch size for each gradient update (representation and actor-critic)
    :param tau: The soft update coefficient of the actor's and the critic heads' targets ("Polyak update", between 0
        and 1)
    :param gamma: The discount factor
    :param train_freq: Update the model every ``train_freq`` steps (int or ``(n, "step" | "episode")``)
    :param gradient_steps: How many gradient steps to do after each rollout (-1: as many as env steps collected)
    :param action_noise: The action noise type (None by default): TD3's exploration noise
    :param replay_buffer_class: Replay buffer class to use (None: selected automatically)
    :param replay_buffer_kwargs: Keyword arguments to pass to the replay buffer on creation
    :param optimize_memory_usage: Enable a memory-efficient variant of the replay buffer
    :param n_steps: n-step returns for the critic's target when > 1; the score model learns from the one-step
        transitions of the same samples (see ``DiffRepSAC``). Not with ``Dict`` observations (as SB3)
    :param policy_delay: Update the actor and the target networks every ``policy_delay`` gradient steps, counted over
        the run; the representation and the critic update at every step
    :param target_policy_noise: Standard deviation of the Gaussian noise added to the target policy's action
        (smoothing noise)
    :param target_noise_clip: Limit for the absolute value of the target policy smoothing noise
    :param stats_window_size: Window size for the rollout logging
    :param tensorboard_log: The log location for tensorboard (if None, no logging)
    :param policy_kwargs: Additional arguments to be passed to the policy on creation (see ``DiffRepTD3Policy``)
    :param verbose: Verbosity level: 0 no output, 1 info, 2 debug
    :param seed: Seed for the pseudo random generators
    :param device: Device (cpu, cuda, ...) on which the code should be run
    :param _init_setup_model: Whether or not to build the network at the creation of the instance
    :param variant: ``None`` (library defaults) or ``"spectral2025"``: the 2025 code's configuration of the Diff-SR
        settings and of the network sizes (see :mod:`sb3_diffrep.common.variants`); arguments passed explicitly
        (not ``None``) override it
    :param encoder_tau: Image observations: Polyak coefficient of the copy of ψ's encoder that computes the latent
        diffusion target, updated with the other targets (see ``DiffRepSAC``; refused without an image input)
    :param ucb_regularization: ``λ`` of the UCB bonus's ``Σ = λI + Σφφᵀ`` (refused, as ``ucb_momentum`` and
        ``ucb_update_interval``, with ``ucb_coef=0``)
    :param ucb_momentum: Rate of the running feature covariance behind ``Σ``
    :param ucb_update_interval: Recompute ``Σ⁻¹`` every this many gradient steps
    :param check_finite: Raise a ``ValueError`` naming the quantity and the step when what the replay buffer would
        store or a loss is NaN or infinite (see ``DiffRepSAC``)
    :param diffrep_kwargs: The Diff-SR settings below, keyword arguments declared once by
        :class:`~sb3_diffrep.common.settings.DiffRepKwargs`, with ``DiffRepSAC``'s meaning and defaults (``None``: the
        default or the variant's value)
    :param representation_updates: Representation (score-matching) updates per gradient step, each on a fresh
        minibatch (0 freezes ψ). Default 1
    :param representation_interval: Run the representation updates only every this many gradient steps. Default 1
    :param representation_lr: Learning rate of ψ, the score head and the reward head (float or schedule). Default 3e-4
    :param representation_pretrain_steps: Score-matching updates on the warm-up transitions before the first critic
        update. Default 0
    :param noise_schedule: ``"beta_cdf"``, ``"vp"``, ``"linear"`` or ``"cosine"``. Default ``"beta_cdf"``
    :param n_noise_levels: Number of noise levels of the schedule. Default 1000
    :param noise_scale: Scale σ of the perturbation noise. Default 0.449
    :param score_target: ``"score"`` or ``"epsilon"``. Default ``"score"``
    :param reward_coef: Weight of the reward-prediction loss on ψ (0 disables the head). Default 0.1
    :param ortho_coef: Weight of the orthonormality regulariser of the critic features (0 disables it)
    :param psi_target_mode: ``"online"``, ``"ema_next"`` or ``"ema"`` (which ψ the critic heads and their target
        read). Default ``"online"``
    :param psi_tau: Polyak coefficient of ψ̄ (None: ``tau``; refused with ``psi_target_mode="online"``)
    :param critic_trains_psi: Whether the critic loss also trains ψ. Default False
    :param exploration_epsilon: Probability of replacing the policy's action by a uniformly random one after
        ``learning_starts``. Default 0
    :param ucb_coef: Scale ``c`` of the elliptical UCB bonus added to the reward in the critic target (0 disables it)
    :param critic_loss_coef: Scale of the critic loss ``c·Σ_k MSE(Q_k, target)``: 1 as in TD3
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
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
        *,
        variant: str | None = None,
        encoder_tau: float = 0.01,
        ucb_regularization: float = 1.0,
        ucb_momentum: float = 0.01,
        ucb_update_interval: int = 10,
        check_finite: bool = True,
        **diffrep_kwargs: Unpack[DiffRepKwargs],
    ):
        super().__init__(
            policy,
            env,
            dict(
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
                seed=seed,
                device=device,
            ),
            variant=variant,
            encoder_tau=encoder_tau,
            ucb_regularization=ucb_regularization,
            ucb_momentum=ucb_momentum,
            ucb_update_interval=ucb_update_interval,
            check_finite=check_finite,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            _init_setup_model=_init_setup_model,
            diffrep_kwargs=diffrep_kwargs,
        )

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
