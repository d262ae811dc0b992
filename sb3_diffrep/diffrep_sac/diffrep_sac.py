"""DiffRepSAC: Soft Actor-Critic on Diffusion Spectral Representations (Diff-SR)."""

from __future__ import annotations

from typing import Any, ClassVar

import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, PyTorchObs, ReplayBufferSamples, Schedule
from stable_baselines3.sac import SAC
from typing_extensions import Unpack

from sb3_diffrep.common.algorithm import StepInputs
from sb3_diffrep.common.settings import DiffRepKwargs
from sb3_diffrep.common.target_critic import TargetCriticAlgorithm
from sb3_diffrep.diffrep_sac.policies import (
    CnnPolicy,
    DiffRepCritic,
    DiffRepRepresentation,
    DiffRepSACPolicy,
    MlpPolicy,
    MultiInputPolicy,
    PsiNetwork,
)


class DiffRepSAC(TargetCriticAlgorithm, SAC):
    """
    Diffusion Spectral Representation (Diff-SR, "Diff-Rep") with Soft Actor-Critic.

    The critic is linear in spectral features of a representation ψ(s, a):
    ``Q_k(s,a) = w_kᵀ ELU(W_k · RFF_k(ψ(s,a))) + b_k``, and ψ is learned by denoising score matching of the next
    state with the factorised score ``ψ(s,a)ᵀ ζ(s̃′, β)``. The diffusion model is never sampled.
    Per gradient step (:meth:`train`): ``representation_updates`` representation updates, each on a fresh minibatch
    (paper Algorithm 1, line 2); then, on the last of those minibatches, SAC's temperature, critic and actor updates
    (in SB3's order) and the target updates.

    Paper: Shribak, Gao, Li, Xiao, Dai, "Diffusion Spectral Representation for Reinforcement Learning",
    NeurIPS 2024, https://arxiv.org/abs/2406.16121.
    Reference code: https://github.com/haotiansun14/rl-rep (Diff-SR-SAC, 2024) and
    https://github.com/typoverflow/spectral-rl2 (DiffSR-TD3, 2025).

    :param policy: The policy model to use: ``"MlpPolicy"`` (vector, ``Discrete``, ``MultiDiscrete`` or
        ``MultiBinary`` observations), ``"CnnPolicy"`` (images), ``"MultiInputPolicy"`` (``Dict`` observations,
        e.g. goal-conditioned with ``HerReplayBuffer``) or a ``DiffRepSACPolicy`` subclass
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param learning_rate: Learning rate of actor, critic and temperature (float or schedule)
    :param buffer_size: Size of the replay buffer
    :param learning_starts: How many steps of the model to collect transitions for before learning starts
    :param batch_size: Minibatch size for each gradient update (representation and actor-critic)
    :param tau: The soft update coefficient of the critic heads' targets ("Polyak update", between 0 and 1)
    :param gamma: The discount factor
    :param train_freq: Update the model every ``train_freq`` steps (int or ``(n, "step" | "episode")``)
    :param gradient_steps: How many gradient steps to do after each rollout (-1: as many as env steps collected)
    :param action_noise: The action noise type (None by default), added to SAC's own exploration
    :param replay_buffer_class: Replay buffer class to use (None: selected automatically)
    :param replay_buffer_kwargs: Keyword arguments to pass to the replay buffer on creation
    :param optimize_memory_usage: Enable a memory-efficient variant of the replay buffer
    :param n_steps: n-step returns for the critic's target when > 1 (SB3's ``NStepReplayBuffer``); the score model
        and the reward head still learn from the one-step transitions ``(s_t, a_t, r_t, s_{t+1})`` of the same
        samples (:mod:`sb3_diffrep.common.buffers`). Not with ``Dict`` observations (as SB3)
    :param ent_coef: Entropy regularization coefficient (``"auto"``, ``"auto_<init>"`` or a float)
    :param target_update_interval: Update the target networks every ``target_update_interval`` gradient steps,
        counted over the whole run (SB3's SAC counts within one ``train()`` call)
    :param target_entropy: Target entropy when learning ``ent_coef`` (``"auto"``: ``-dim(A)``)
    :param use_sde: Whether to use generalized State Dependent Exploration (gSDE)
    :param sde_sample_freq: Sample a new noise matrix every n steps when using gSDE (-1: once per rollout)
    :param use_sde_at_warmup: Whether to use gSDE instead of uniform sampling during the warm up phase
    :param variant: ``None`` (library defaults), ``"neurips2024"`` or ``"spectral2025"``: a reference configuration
        of all Diff-SR settings below and of the network sizes (see :mod:`sb3_diffrep.common.variants`).
        Arguments passed explicitly (not ``None``) override the variant. The Diff-SR settings, ``representation_updates``
        to ``temperature_loss`` (not ``encoder_tau``, ``ucb_regularization``, ``ucb_momentum``, ``ucb_update_interval``),
        are keyword arguments declared once,
        by :class:`~sb3_diffrep.common.settings.DiffRepKwargs` (``**diffrep_kwargs``)
    :param representation_updates: Representation (score-matching) updates per gradient step, each on a fresh minibatch
        (int >= 0; 0 freezes ψ). Default 1 (2024 code: 4)
    :param representation_interval: Run the ``representation_updates`` representation updates only every this many gradient
        steps, counted over the run (the critic and actor update at every step; in between they take a fresh
        minibatch). Default 1 (both reference codes); 2 makes a gradient step about a quarter cheaper
        (docs/perf-notes.md), at the sample-efficiency cost measured there
    :param representation_lr: Learning rate of ψ, the score head and the reward head (float or schedule).
        Default 3e-4 (2024 code: 3e-3, 2025 code: 1e-4)
    :param representation_pretrain_steps: Score-matching updates of ψ (and of the score and reward heads) on the
        warm-up transitions, each on a fresh minibatch, before the first critic update (at the model's first gradient
        step only: a loaded or resumed model does not pre-train again). Default 0 (none, as both reference codes)
    :param noise_schedule: ``"beta_cdf"`` (2024 code: ᾱ = 1 − BetaCDF(x; 0.3, 0.1), low noise only), ``"vp"``
        (2025 code), ``"linear"`` (DDPM) or ``"cosine"``. Default ``"beta_cdf"``
    :param n_noise_levels: Number of noise levels of the schedule. Default 1000
    :param noise_scale: Scale σ of the perturbation noise, ``s̃′ = √ᾱ s′ + σ√(1 − ᾱ) ε``. Default 0.449 (2024 code)
    :param score_target: ``"score"`` (2024 code: σ·score with its level weighting) or ``"epsilon"``
        (2025 code: ε-prediction). Default ``"score"``
    :param reward_coef: Weight of the reward-prediction loss on ψ (0 disables the head). Default 0.1
        (2025 code; the 2024 code has none)
    :param ortho_coef: Weight of the orthonormality regulariser of the critic features in the critic loss
        (0 disables it, as in every released configuration)
    :param psi_target_mode: ``"online"`` (ψ for all features, 2024 code), ``"ema_next"`` (a Polyak copy ψ̄ for
        the next-state features of the Bellman target) or ``"ema"`` (ψ̄ for all critic and actor features,
        2025 code). Default ``"online"``
    :param psi_tau: Polyak coefficient of ψ̄ (None: ``tau``). Refused with ``psi_target_mode="online"`` (no ψ̄)
    :param encoder_tau: Image observations (``CnnPolicy``) and image keys of ``Dict`` observations: Polyak
        coefficient of the copy of ψ's encoder that computes the latent diffusion target (0.01, the authors' image
        code), updated with the other targets. A value other than the default is refused without an image input
    :param critic_trains_psi: Whether the critic loss also trains ψ (as the image code does). ψ keeps one optimizer,
        the representation's (``representation_lr``), which then takes a second step per gradient step on the critic
        loss's gradient. Default False
    :param exploration_epsilon: Probability of replacing the policy's action by a uniformly random one after
        ``learning_starts`` (0.01 in the 2024 code). Default 0
    :param ucb_coef: Scale ``c`` of the elliptical UCB bonus ``c·√(φᵀΣ⁻¹φ)`` added to the reward in the critic
        target (paper Algorithm 1; 0 disables it, as in both reference codes)
    :param ucb_regularization: ``λ`` of ``Σ = λI + Σφφᵀ``. Like ``ucb_momentum`` and ``ucb_update_interval``, a value
        other than the default is refused with ``ucb_coef=0`` (a setting that cannot act is refused, naming it)
    :param ucb_momentum: Rate of the running feature covariance behind ``Σ``
    :param ucb_update_interval: Recompute ``Σ⁻¹`` every this many gradient steps
    :param critic_loss_coef: Scale of the critic loss ``c·Σ_k MSE(Q_k, target)``: 0.5 as in SB3 (2024 code: 1)
    :param temperature_loss: ``"log_alpha"`` (SB3: ``−log α·(log π + H̄)``) or ``"alpha"`` (2024 code:
        ``α·(−log π − H̄)``, whose gradient in ``log α`` is smaller by the factor α)
    :param check_finite: Raise a ``ValueError`` naming the quantity and the step when what the replay buffer would
        store (observation, next observation — for an episode that ended, the terminal observation — and reward,
        un-normalised under ``VecNormalize``) or a loss (score, reward head, critic, actor, entropy) is NaN or
        infinite, before it is stored or reaches an optimizer. The checks use values already computed (a few
        ``np.isfinite`` per env step, the logged losses), so they cost little; ``False`` turns them off
    :param stats_window_size: Window size for the rollout logging
    :param tensorboard_log: The log location for tensorboard (if None, no logging)
    :param policy_kwargs: Additional arguments to be passed to the policy on creation (see ``DiffRepSACPolicy``)
    :param verbose: Verbosity level: 0 no output, 1 info, 2 debug
    :param seed: Seed for the pseudo random generators
    :param device: Device (cpu, cuda, ...) on which the code should be run
    :param _init_setup_model: Whether or not to build the network at the creation of the instance
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }
    policy: DiffRepSACPolicy
    critic: DiffRepCritic  # type: ignore[assignment]
    critic_target: DiffRepCritic  # type: ignore[assignment]
    representation: DiffRepRepresentation
    psi_target: PsiNetwork | None

    def __init__(
        self,
        policy: str | type[DiffRepSACPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 3e-4,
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
        ent_coef: str | float = "auto",
        target_update_interval: int = 1,
        target_entropy: str | float = "auto",
        use_sde: bool = False,
        sde_sample_freq: int = -1,
        use_sde_at_warmup: bool = False,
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
                ent_coef=ent_coef,
                target_update_interval=target_update_interval,
                target_entropy=target_entropy,
                use_sde=use_sde,
                sde_sample_freq=sde_sample_freq,
                use_sde_at_warmup=use_sde_at_warmup,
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

    def _step_inputs(self, replay_data: ReplayBufferSamples, logs: dict[str, list[float]], step: int) -> StepInputs:
        """SAC's order: ``a_π ~ π(·|s)`` and the temperature update before the critic."""
        actions_pi, log_prob = self._actor_action_log_prob(replay_data.observations, step)
        log_prob = log_prob.reshape(-1, 1)
        return StepInputs(self._entropy_coefficient_step(log_prob, logs, step), actions_pi, log_prob)

    def _entropy_coefficient_step(self, log_prob: th.Tensor, logs: dict[str, list[float]], step: int = 0) -> th.Tensor:
        """
        SAC's temperature update (before the critic, as in SB3; see ``_temperature_step``).

        :param log_prob: ``log π(a_π|s)`` of the minibatch, shape ``(B, 1)``
        :param logs: Where to append ``ent_coef`` / ``ent_coef_loss``
        :param step: Gradient step (over the run), for error messages
        :return: The (detached) entropy coefficient α to use in this step
        """
        ent_coef = self._ent_coef(logs)
        self._temperature_step(log_prob, logs, step)
        return ent_coef

    def _next_actions(self, replay_data: ReplayBufferSamples, step: int) -> tuple[th.Tensor, th.Tensor | None]:
        """``a′ ~ π(·|s′)`` and ``log π(a′|s′)``, for the soft Bellman target."""
        with th.no_grad():
            return self._actor_action_log_prob(replay_data.next_observations, step)

    def _actor_step(self, observations: PyTorchObs, inputs: StepInputs, logs: dict[str, list[float]], step: int) -> None:
        """SAC's actor update on this step's ``a_π`` (see ``_soft_actor_update``)."""
        assert inputs.actions_pi is not None and inputs.log_prob is not None and inputs.ent_coef is not None
        self._soft_actor_update(observations, inputs.actions_pi, inputs.log_prob, inputs.ent_coef, logs, step)

    def _targets_due(self, step: int) -> bool:
        """Every ``target_update_interval``-th gradient step, counted over the whole run."""
        return step % self.target_update_interval == 0
