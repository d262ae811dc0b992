"""DiffRepSAC: Soft Actor-Critic on Diffusion Spectral Representations (Diff-SR)."""

from __future__ import annotations

import io
import math
import pathlib
from collections import defaultdict
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import maybe_make_env
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, PyTorchObs, ReplayBufferSamples, Schedule
from stable_baselines3.common.utils import FloatSchedule, get_parameters_by_name, polyak_update, update_learning_rate
from stable_baselines3.common.vec_env import VecFrameStack, unwrap_vec_wrapper
from stable_baselines3.sac import SAC
from torch.nn import functional as F

from sb3_diffrep.common.bonus import EllipticalBonus
from sb3_diffrep.common.losses import SCORE_TARGETS, denoising_score_matching_loss, orthonormality_regularizer
from sb3_diffrep.common.noise_schedules import NoiseSchedule, make_alpha_bar
from sb3_diffrep.diffrep_sac.policies import (
    PSI_TARGET_MODES,
    DiffRepCritic,
    DiffRepRepresentation,
    CnnPolicy,
    DiffRepSACPolicy,
    MlpPolicy,
    MultiInputPolicy,
)
from sb3_diffrep.diffrep_sac.variants import resolve_variant

SelfDiffRepSAC = TypeVar("SelfDiffRepSAC", bound="DiffRepSAC")


@contextmanager
def _frozen(modules: list[th.nn.Module]) -> Iterator[None]:
    """
    Switch off ``requires_grad`` of the trainable parameters of ``modules`` inside the block (no gradient is computed
    for them), and switch it back on afterwards for those parameters only.
    """
    parameters = [param for module in modules for param in module.parameters() if param.requires_grad]
    for param in parameters:
        param.requires_grad_(False)
    try:
        yield
    finally:
        for param in parameters:
            param.requires_grad_(True)


def _concatenate_observations(first: PyTorchObs, second: PyTorchObs) -> PyTorchObs:
    """Stack two observation batches (tensors or dicts of tensors) along the batch dimension."""
    if isinstance(first, dict):
        assert isinstance(second, dict)
        return {key: th.cat([first[key], second[key]]) for key in first}
    assert isinstance(second, th.Tensor)
    return th.cat([first, second])


# Arguments that shape the policy's networks: DiffRepSAC passes them on through ``policy_kwargs``.
_POLICY_ARGUMENTS = ("psi_target_mode", "critic_trains_psi")


def _check_coefficient(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) or value < 0:
        raise ValueError(f"{name} must be a finite float >= 0 (0 disables it), got {value!r}")
    return float(value)


def _check_positive(name: str, value: Any, accepted: str = "a finite float > 0") -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not (value > 0 and math.isfinite(value)):
        raise ValueError(f"{name} must be {accepted}, got {value!r}")
    return float(value)


def _check_fraction(name: str, value: Any, low_open: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not (0 < value <= 1 if low_open else 0 <= value <= 1):
        interval = "(0, 1]" if low_open else "[0, 1]"
        raise ValueError(f"{name} must be a float in {interval}, got {value!r}")
    return float(value)


class DiffRepSAC(SAC):
    """
    Diffusion Spectral Representation (Diff-SR, "Diff-Rep") with Soft Actor-Critic.

    The critic is linear in spectral features of a representation ψ(s, a):
    ``Q_k(s,a) = w_kᵀ ELU(W_k · RFF_k(ψ(s,a))) + b_k``, and ψ is learned by denoising score matching of the next
    state with the factorised score ``ψ(s,a)ᵀ ζ(s̃′, β)``. The diffusion model is never sampled.
    Per gradient step: ``feature_updates`` representation updates (each on a fresh minibatch), then SAC's critic,
    actor and temperature updates on the last of those minibatches, then the target updates.

    Paper: Shribak, Gao, Li, Xiao, Dai, "Diffusion Spectral Representation for Reinforcement Learning",
    NeurIPS 2024, https://arxiv.org/abs/2406.16121.
    Reference code: https://github.com/haotiansun14/rl-rep (Diff-SR-SAC, 2024) and
    https://github.com/typoverflow/spectral-rl2 (DiffSR-TD3, 2025).

    :param policy: The policy model to use: ``"MlpPolicy"`` (vector observations), ``"CnnPolicy"`` (images),
        ``"MultiInputPolicy"`` (``Dict`` observations, e.g. goal-conditioned with ``HerReplayBuffer``) or a
        ``DiffRepSACPolicy`` subclass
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
    :param n_steps: When n_step > 1, uses n-step returns (with the NStepReplayBuffer)
    :param ent_coef: Entropy regularization coefficient (``"auto"``, ``"auto_<init>"`` or a float)
    :param target_update_interval: Update the target networks every ``target_update_interval`` gradient steps,
        counted over the whole run (SB3's SAC counts within one ``train()`` call)
    :param target_entropy: Target entropy when learning ``ent_coef`` (``"auto"``: ``-dim(A)``)
    :param use_sde: Whether to use generalized State Dependent Exploration (gSDE)
    :param sde_sample_freq: Sample a new noise matrix every n steps when using gSDE (-1: once per rollout)
    :param use_sde_at_warmup: Whether to use gSDE instead of uniform sampling during the warm up phase
    :param variant: ``None`` (library defaults), ``"neurips2024"`` or ``"spectral2025"``: a reference configuration
        of all Diff-SR settings below and of the network sizes (see :mod:`sb3_diffrep.diffrep_sac.variants`).
        Arguments passed explicitly (not ``None``) override the variant.
    :param feature_updates: Representation (score-matching) updates per gradient step, each on a fresh minibatch
        (int >= 0; 0 freezes ψ). Default 1 (2024 code: 4)
    :param representation_lr: Learning rate of ψ, the score head and the reward head (float or schedule).
        Default 3e-4 (2024 code: 3e-3, 2025 code: 1e-4)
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
    :param psi_tau: Polyak coefficient of ψ̄ (None: ``tau``)
    :param encoder_tau: Image observations (``CnnPolicy``): Polyak coefficient of the copy of ψ's encoder that
        computes the latent diffusion target (0.01, the authors' image code), updated with the other targets
    :param critic_trains_psi: Whether the critic loss also trains ψ (as the image code does). Default False
    :param exploration_epsilon: Probability of replacing the policy's action by a uniformly random one after
        ``learning_starts`` (0.01 in the 2024 code). Default 0
    :param ucb_coef: Scale ``c`` of the elliptical UCB bonus ``c·√(φᵀΣ⁻¹φ)`` added to the reward in the critic
        target (paper Algorithm 1; 0 disables it, as in both reference codes)
    :param ucb_regularization: ``λ`` of ``Σ = λI + Σφφᵀ``
    :param ucb_momentum: Rate of the running feature covariance behind ``Σ``
    :param ucb_update_interval: Recompute ``Σ⁻¹`` every this many gradient steps
    :param check_finite: Raise a ``ValueError`` naming the quantity and the step when an observation, a reward or
        a loss (score, reward head, critic, actor, entropy) is NaN or infinite, before it reaches an optimizer.
        The checks use values already computed (one ``np.isfinite`` per env step, the logged losses), so they
        cost little; ``False`` turns them off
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
        feature_updates: int | None = None,
        representation_lr: float | Schedule | None = None,
        noise_schedule: str | None = None,
        n_noise_levels: int | None = None,
        noise_scale: float | None = None,
        score_target: str | None = None,
        reward_coef: float | None = None,
        ortho_coef: float | None = None,
        psi_target_mode: str | None = None,
        psi_tau: float | None = None,
        encoder_tau: float = 0.01,
        critic_trains_psi: bool | None = None,
        exploration_epsilon: float | None = None,
        ucb_coef: float | None = None,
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
    ):
        settings, policy_kwargs = resolve_variant(
            variant,
            dict(
                feature_updates=feature_updates,
                representation_lr=representation_lr,
                noise_schedule=noise_schedule,
                n_noise_levels=n_noise_levels,
                noise_scale=noise_scale,
                score_target=score_target,
                reward_coef=reward_coef,
                ortho_coef=ortho_coef,
                psi_target_mode=psi_target_mode,
                psi_tau=psi_tau,
                critic_trains_psi=critic_trains_psi,
                exploration_epsilon=exploration_epsilon,
                ucb_coef=ucb_coef,
            ),
            policy_kwargs,
        )
        self._check_settings(settings, ucb_regularization, ucb_momentum, ucb_update_interval)
        for name in _POLICY_ARGUMENTS:
            if name in policy_kwargs and policy_kwargs[name] != settings[name]:
                raise ValueError(
                    f"policy_kwargs[{name!r}]={policy_kwargs[name]!r} conflicts with {name}={settings[name]!r}: "
                    f"set it as a DiffRepSAC argument"
                )
            policy_kwargs[name] = settings[name]
        if "reward_head" in policy_kwargs and bool(policy_kwargs["reward_head"]) != (settings["reward_coef"] > 0):
            raise ValueError("policy_kwargs['reward_head'] is set from reward_coef (> 0 builds the head); do not pass it")
        policy_kwargs["reward_head"] = settings["reward_coef"] > 0
        if env is not None:
            # Make the env here (as SB3 would) to give a clear error for unsupported action spaces.
            env = maybe_make_env(env, verbose)
            if not isinstance(env.action_space, spaces.Box):
                raise ValueError(f"DiffRepSAC supports Box (continuous) action spaces only, got {env.action_space}")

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
            ent_coef=ent_coef,
            target_update_interval=target_update_interval,
            target_entropy=target_entropy,
            use_sde=use_sde,
            sde_sample_freq=sde_sample_freq,
            use_sde_at_warmup=use_sde_at_warmup,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
        )
        self.variant = variant
        self.feature_updates: int = settings["feature_updates"]
        self.representation_lr: float | Schedule = settings["representation_lr"]
        self.noise_schedule_name: str = settings["noise_schedule"]
        self.n_noise_levels: int = settings["n_noise_levels"]
        self.noise_scale: float = settings["noise_scale"]
        self.score_target: str = settings["score_target"]
        self.reward_coef: float = settings["reward_coef"]
        self.ortho_coef: float = settings["ortho_coef"]
        self.psi_target_mode: str = settings["psi_target_mode"]
        self.psi_tau: float = tau if settings["psi_tau"] is None else settings["psi_tau"]
        self.encoder_tau = _check_fraction("encoder_tau", encoder_tau)
        self.critic_trains_psi: bool = settings["critic_trains_psi"]
        self.exploration_epsilon: float = settings["exploration_epsilon"]
        self.ucb_coef: float = settings["ucb_coef"]
        self.ucb_regularization = ucb_regularization
        self.ucb_momentum = ucb_momentum
        self.ucb_update_interval = ucb_update_interval
        self.ucb_bonus: EllipticalBonus | None = None
        if not isinstance(check_finite, bool):
            raise ValueError(f"check_finite must be a bool, got {check_finite!r}")
        self.check_finite = check_finite

        if _init_setup_model:
            self._setup_model()

    @staticmethod
    def _check_settings(
        settings: dict[str, Any], ucb_regularization: float, ucb_momentum: float, ucb_update_interval: int
    ) -> None:
        """Validate the resolved Diff-SR settings, naming the offending argument."""
        feature_updates = settings["feature_updates"]
        if isinstance(feature_updates, bool) or not isinstance(feature_updates, int | np.integer) or feature_updates < 0:
            raise ValueError(f"feature_updates must be an int >= 0, got {feature_updates!r}")
        settings["feature_updates"] = int(feature_updates)
        if not callable(settings["representation_lr"]):
            _check_positive("representation_lr", settings["representation_lr"], "a finite float > 0 or a schedule")
        make_alpha_bar(settings["noise_schedule"], settings["n_noise_levels"])  # raises on unknown name / bad count
        _check_positive("noise_scale", settings["noise_scale"])
        if settings["score_target"] not in SCORE_TARGETS:
            raise ValueError(f"Unknown score_target {settings['score_target']!r}: expected one of {list(SCORE_TARGETS)}")
        for name in ("reward_coef", "ortho_coef", "ucb_coef"):
            settings[name] = _check_coefficient(name, settings[name])
        if settings["psi_target_mode"] not in PSI_TARGET_MODES:
            raise ValueError(
                f"Unknown psi_target_mode {settings['psi_target_mode']!r}: expected one of {list(PSI_TARGET_MODES)}"
            )
        if settings["psi_tau"] is not None:
            settings["psi_tau"] = _check_fraction("psi_tau", settings["psi_tau"])
        if not isinstance(settings["critic_trains_psi"], bool):
            raise ValueError(f"critic_trains_psi must be a bool, got {settings['critic_trains_psi']!r}")
        settings["exploration_epsilon"] = _check_fraction("exploration_epsilon", settings["exploration_epsilon"])
        if settings["ucb_coef"] > 0:
            _check_positive("ucb_regularization", ucb_regularization)
            _check_fraction("ucb_momentum", ucb_momentum, low_open=True)
            if isinstance(ucb_update_interval, bool) or not isinstance(ucb_update_interval, int) or ucb_update_interval < 1:
                raise ValueError(f"ucb_update_interval must be an int >= 1, got {ucb_update_interval!r}")

    def _setup_model(self) -> None:
        self._detect_frame_stack()
        super()._setup_model()
        self.noise_schedule = NoiseSchedule(
            self.noise_schedule_name, self.n_noise_levels, self.noise_scale, device=self.device
        )
        self.representation_lr_schedule = FloatSchedule(self.representation_lr)
        update_learning_rate(self.representation.optimizer, self.representation_lr_schedule(1.0))
        self.ucb_bonus = None
        if self.ucb_coef > 0:
            self.ucb_bonus = EllipticalBonus(
                self.critic.heads[0].features_dim,
                coef=self.ucb_coef,
                regularization=self.ucb_regularization,
                momentum=self.ucb_momentum,
                update_interval=self.ucb_update_interval,
            ).to(self.device)

    def _detect_frame_stack(self) -> None:
        """
        With vector (or ``Dict``) observations stacked by ``VecFrameStack`` (the zoo's ``frame_stack``), diffuse only the
        newest frame of the next observation: set ``policy_kwargs["stacked_frames"]`` to the stack size unless given.
        """
        if self.env is None or "stacked_frames" in self.policy_kwargs:
            return
        frame_stack = unwrap_vec_wrapper(self.env, VecFrameStack)
        space = self.observation_space
        vector = isinstance(space, spaces.Dict) or (isinstance(space, spaces.Box) and len(space.shape) == 1)
        if isinstance(frame_stack, VecFrameStack) and vector:
            self.policy_kwargs["stacked_frames"] = frame_stack.stacked_obs.n_stack

    def _create_aliases(self) -> None:
        super()._create_aliases()
        self.representation = self.policy.representation
        self.psi_target = self.policy.psi_target
        # ψ is batched over (s, a) and (s′, a′) unless it normalises over its batch (a BatchNorm in a custom extractor).
        self._batch_psi = not any(
            isinstance(module, th.nn.modules.batchnorm._BatchNorm) for module in self.critic.psi.modules()
        )

    def _sample_action(
        self, learning_starts: int, action_noise: ActionNoise | None = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        """SAC's action sampling, plus ``exploration_epsilon``-greedy uniform actions after ``learning_starts``."""
        action, buffer_action = super()._sample_action(learning_starts, action_noise, n_envs)
        if self.exploration_epsilon > 0 and self.num_timesteps >= learning_starts:
            explore = self.action_space.np_random.random(n_envs) < self.exploration_epsilon
            if explore.any():
                random_action = np.array([self.action_space.sample() for _ in range(int(explore.sum()))])
                buffer_action = buffer_action.copy()
                buffer_action[explore] = self.policy.scale_action(random_action)
                action = self.policy.unscale_action(buffer_action)
        return action, buffer_action

    def _check_loss(self, name: str, value: float, gradient_step: int) -> float:
        """Raise if a loss is not finite (when ``check_finite``); return it unchanged otherwise."""
        if self.check_finite and not math.isfinite(value):
            raise ValueError(
                f"Non-finite {name} ({value}) at gradient step {self._n_updates + gradient_step} "
                f"(env step {self.num_timesteps}); no optimizer was stepped with it. Check the observations and rewards "
                f"(e.g. with VecNormalize or VecCheckNan), or lower the learning rates"
            )
        return value

    def _actor_action_log_prob(self, observations: th.Tensor, gradient_step: int) -> tuple[th.Tensor, th.Tensor]:
        """``actor.action_log_prob``, turning torch's distribution-argument error into one that names the step."""
        try:
            return self.actor.action_log_prob(observations)
        except ValueError as error:
            if not self.check_finite:
                raise
            raise ValueError(
                f"Non-finite actor output (the Gaussian's mean or std) at gradient step {self._n_updates + gradient_step} "
                f"(env step {self.num_timesteps}); the actor's parameters have diverged"
            ) from error

    def _store_transition(
        self,
        replay_buffer: ReplayBuffer,
        buffer_action: np.ndarray,
        new_obs: np.ndarray | dict[str, np.ndarray],
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        """SAC's transition storage, refusing non-finite observations and rewards (when ``check_finite``)."""
        if self.check_finite:
            observations = list(new_obs.values()) if isinstance(new_obs, dict) else [new_obs]
            for name, values in [*(("observation", obs) for obs in observations), ("reward", reward)]:
                finite = np.isfinite(values)
                if not finite.all():
                    env_indices = np.flatnonzero(~finite.reshape(finite.shape[0], -1).all(axis=1)).tolist()
                    raise ValueError(
                        f"Non-finite {name} from the environment at env step {self.num_timesteps} (env index "
                        f"{env_indices}): {values[env_indices[0]]!r}; it was not stored in the replay buffer. "
                        f"Pass check_finite=False to store it anyway"
                    )
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)

    def _critic_psi(self, replay_data: ReplayBufferSamples, next_actions: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """
        ψ features of the critic's current pairs ``(s, a)`` and of the target's next pairs ``(s′, a′)``.

        When both are read from the same network without gradient (``psi_target_mode="online"``, the critic not
        training ψ), the two batches go through ψ in one forward pass (equal to two passes up to floating-point
        rounding; not done when ψ contains BatchNorm, whose statistics would mix the batches).

        :param replay_data: The minibatch
        :param next_actions: ``a′ ~ π(·|s′)``
        :return: ``(ψ(s, a), ψ_target(s′, a′))``
        """
        if self.critic.psi is self.critic_target.psi and not self.critic_trains_psi and self._batch_psi:
            with th.no_grad():
                observations = _concatenate_observations(replay_data.observations, replay_data.next_observations)
                both = self.critic.psi(observations, th.cat([replay_data.actions, next_actions]))
            return both[: replay_data.actions.shape[0]], both[replay_data.actions.shape[0] :]
        with th.set_grad_enabled(self.critic_trains_psi):
            psi = self.critic.psi(replay_data.observations, replay_data.actions)
        with th.no_grad():
            next_psi = self.critic_target.psi(replay_data.next_observations, next_actions)
        return psi, next_psi

    def _representation_losses(self, replay_data: ReplayBufferSamples) -> dict[str, th.Tensor]:
        """
        Representation objective on one minibatch: denoising score matching of the next state with the factorised
        score ψ(s,a)ᵀζ(s̃′, β) (paper Sec. 3.2), plus the optional reward-prediction loss on ψ.

        :param replay_data: A minibatch
        :return: ``{"loss": total, "score_loss": ..., "reward_loss": ... (if enabled), "psi_norm": ...}``
        """
        psi = self.representation.psi(replay_data.observations, replay_data.actions)
        next_state = self.policy.diffusion_target(replay_data.next_observations)
        levels = self.noise_schedule.sample_levels(next_state.shape[0])
        noisy_next_state, noise, alpha_bar = self.noise_schedule.perturb(next_state, levels)
        prediction = self.representation.score_head(psi, noisy_next_state, levels, alpha_bar)
        score_loss = denoising_score_matching_loss(prediction, noise, alpha_bar, self.noise_scale, self.score_target)
        losses = {"score_loss": score_loss, "loss": score_loss, "psi_norm": psi.detach().norm(dim=-1).mean()}
        if self.representation.reward_head is not None:
            # r ≈ θ_rᵀ φ(s,a): pushes the reward into the span of the features (linear-MDP assumption).
            reward_loss = F.mse_loss(self.representation.reward_head(psi), replay_data.rewards)
            losses["reward_loss"] = reward_loss
            losses["loss"] = score_loss + self.reward_coef * reward_loss
        return losses

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        self.policy.set_training_mode(True)
        optimizers = [self.actor.optimizer, self.critic.optimizer]
        if self.ent_coef_optimizer is not None:
            optimizers += [self.ent_coef_optimizer]
        self._update_learning_rate(optimizers)
        representation_lr = self.representation_lr_schedule(self._current_progress_remaining)
        update_learning_rate(self.representation.optimizer, representation_lr)

        logs: dict[str, list[float]] = defaultdict(list)
        for gradient_step in range(gradient_steps):
            # 1. Representation: `feature_updates` score-matching steps on ψ, ζ (and the reward head),
            #    each on a fresh minibatch (paper Algorithm 1, line 2).
            replay_data = None
            for _ in range(self.feature_updates):
                replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
                losses = self._representation_losses(replay_data)
                for key in ("score_loss", "reward_loss", "psi_norm"):
                    if key in losses:
                        logs[key].append(self._check_loss(key, losses[key].item(), gradient_step))
                self.representation.optimizer.zero_grad()
                losses["loss"].backward()
                self.representation.optimizer.step()
            # The actor-critic step uses the last representation minibatch, as the 2024 code does.
            if replay_data is None:
                replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma

            if self.use_sde:
                self.actor.reset_noise()
            actions_pi, log_prob = self._actor_action_log_prob(replay_data.observations, gradient_step)
            log_prob = log_prob.reshape(-1, 1)
            ent_coef = self._entropy_coefficient_step(log_prob, logs, gradient_step)

            # 2. Critic: Q_k = w_kᵀ φ_k(s,a) + b_k with φ_k = ELU(W_k RFF_k(ψ(s,a))), soft Bellman target with
            #    clipped double Q. ψ is not trained by this loss unless `critic_trains_psi`.
            with th.no_grad():
                next_actions, next_log_prob = self._actor_action_log_prob(replay_data.next_observations, gradient_step)
            psi, next_psi = self._critic_psi(replay_data, next_actions)
            head_outputs = [q_net.features(psi) for q_net in self.critic.heads]
            current_q_values = [q_net.output(phi) for q_net, (phi, _) in zip(self.critic.heads, head_outputs, strict=True)]
            rewards = replay_data.rewards
            if self.ucb_bonus is not None:
                # Optimism (paper Algorithm 1): r + c·√(φᵀ Σ⁻¹ φ), Σ = λI + Σ φφᵀ.
                phi = head_outputs[0][0].detach()
                self.ucb_bonus.update(phi, self.replay_buffer.size() * self.n_envs)  # type: ignore[union-attr]
                bonus = self.ucb_bonus(phi)
                rewards = rewards + bonus
                logs["ucb_bonus"].append(bonus.mean().item())
            with th.no_grad():
                next_q_values = th.cat(self.critic_target.q_values(next_psi), dim=1)
                next_q_values, _ = th.min(next_q_values, dim=1, keepdim=True)
                next_q_values = next_q_values - ent_coef * next_log_prob.reshape(-1, 1)
                target_q_values = rewards + (1 - replay_data.dones) * discounts * next_q_values
            critic_loss = 0.5 * sum(F.mse_loss(current_q, target_q_values) for current_q in current_q_values)
            assert isinstance(critic_loss, th.Tensor)
            logs["critic_loss"].append(self._check_loss("critic_loss", critic_loss.item(), gradient_step))
            if self.ortho_coef > 0:
                ortho_loss = sum(orthonormality_regularizer(pre) for _, pre in head_outputs)
                assert isinstance(ortho_loss, th.Tensor)
                logs["ortho_loss"].append(self._check_loss("ortho_loss", ortho_loss.item(), gradient_step))
                critic_loss = critic_loss + self.ortho_coef * ortho_loss
            self.critic.optimizer.zero_grad()
            critic_loss.backward()
            self.critic.optimizer.step()

            # 3. Actor: as SAC, through Q(s, a_π(s)) = heads(ψ(s, a_π(s))); only the actor is stepped, so ψ and the
            #    heads are frozen for this backward pass (SB3's SAC computes and discards their gradients).
            with _frozen([self.critic, self.critic.psi]):
                q_values_pi = th.cat(self.critic(replay_data.observations, actions_pi), dim=1)
            min_qf_pi, _ = th.min(q_values_pi, dim=1, keepdim=True)
            actor_loss = (ent_coef * log_prob - min_qf_pi).mean()
            logs["actor_loss"].append(self._check_loss("actor_loss", actor_loss.item(), gradient_step))
            self.actor.optimizer.zero_grad()
            actor_loss.backward()
            self.actor.optimizer.step()

            # 4. Targets: critic heads (and ψ̄), counted over the whole run.
            if (self._n_updates + gradient_step) % self.target_update_interval == 0:
                polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
                polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)
                if self.psi_target is not None:
                    polyak_update(self.representation.psi.parameters(), self.psi_target.parameters(), self.psi_tau)
                target_encoder = self.policy.target_encoder
                if target_encoder is not None:
                    assert self.representation.psi.features_extractor is not None
                    encoder = self.representation.psi.features_extractor
                    polyak_update(encoder.parameters(), target_encoder.parameters(), self.encoder_tau)
                    # running statistics of normalisation layers, if the encoder has any, are copied (as SB3 does)
                    polyak_update(
                        get_parameters_by_name(encoder, ["running_"]),
                        get_parameters_by_name(target_encoder, ["running_"]),
                        1.0,
                    )

        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/representation_lr", representation_lr)
        for key, values in logs.items():
            self.logger.record(f"train/{key}", float(np.mean(values)))

    def _entropy_coefficient_step(
        self, log_prob: th.Tensor, logs: dict[str, list[float]], gradient_step: int = 0
    ) -> th.Tensor:
        """
        SAC's temperature update (before the critic, as in SB3): ``J(α) = −E[log α · (log π + H̄)]``.

        :param log_prob: ``log π(a_π|s)`` of the minibatch, shape ``(B, 1)``
        :param logs: Where to append ``ent_coef`` / ``ent_coef_loss``
        :param gradient_step: Index of the gradient step in this ``train()`` call (for error messages)
        :return: The (detached) entropy coefficient α to use in this step
        """
        if self.ent_coef_optimizer is None or self.log_ent_coef is None:
            logs["ent_coef"].append(self.ent_coef_tensor.item())
            return self.ent_coef_tensor
        ent_coef = th.exp(self.log_ent_coef.detach())
        assert isinstance(self.target_entropy, float)
        ent_coef_loss = -(self.log_ent_coef * (log_prob + self.target_entropy).detach()).mean()
        logs["ent_coef"].append(ent_coef.item())
        logs["ent_coef_loss"].append(self._check_loss("ent_coef_loss", ent_coef_loss.item(), gradient_step))
        self.ent_coef_optimizer.zero_grad()
        ent_coef_loss.backward()
        self.ent_coef_optimizer.step()
        return ent_coef

    def learn(
        self: SelfDiffRepSAC,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "DiffRepSAC",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfDiffRepSAC:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfDiffRepSAC],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | str | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> SelfDiffRepSAC:
        """
        SB3's ``load``, also accepting an env id for ``env`` (made as the constructor makes it).

        :param path: Path (or file object) of the saved model
        :param env: The environment to attach: a Gym env, a VecEnv, an env id or None
        :param device: Device to load the networks on
        :param custom_objects: Objects to replace on load (see SB3)
        :param print_system_info: Print the system info of the saving and the loading machine
        :param force_reset: Reset the env before the next ``learn``
        :param kwargs: Attributes to override on load
        :return: The model
        """
        if isinstance(env, str):
            env = maybe_make_env(env, verbose=0)
        return super().load(
            path,
            env=env,
            device=device,
            custom_objects=custom_objects,
            print_system_info=print_system_info,
            force_reset=force_reset,
            **kwargs,
        )

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "representation", "psi_target", "noise_schedule", "ucb_bonus"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, saved_pytorch_variables = super()._get_torch_save_params()
        state_dicts.append("representation.optimizer")
        if self.ucb_bonus is not None:
            state_dicts.append("ucb_bonus")
        return state_dicts, saved_pytorch_variables
