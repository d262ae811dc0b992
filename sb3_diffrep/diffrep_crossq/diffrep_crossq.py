"""
DiffRepCrossQ: CrossQ on Diffusion Spectral Representations (Diff-SR).

Design decisions (issue #15):

* Batch renormalisation sits where CrossQ puts it, before every linear layer of each Q head, here after the RFF
  layer: ``RFF(ψ) → (BatchRenorm1d → Linear → ReLU) × 2 → BatchRenorm1d → Linear(1)``. ψ, the score head and the
  reward head have none: score matching sees ψ as in DiffRepSAC.
* ψ's output is not normalised by default (``policy_kwargs["psi_batch_norm"]=False``). A ``BatchRenorm1d`` on ψ before
  the RFF layers is an option; on Pendulum-v1 (5 000 steps, 2 seeds, the shipped entry) the two are equal within the
  seed spread (−146.4 without, −150.0 with; CrossQ −144.0; ``scripts/crossq_psi_norm.py``), so the default is the
  simpler one, which keeps the scale of ψ that the RFF frequencies see the one score matching gives.
* No target networks, and no Polyak copy of ψ: ψ is trained by score matching only (the critic loss does not reach it
  unless ``critic_trains_psi``), at its own slower rate, so it needs no target to stabilise the Bellman target; and a
  ψ̄ for the next pairs would feed the jointly normalised batch with features of two different networks, the
  mismatch that CrossQ's joint forward pass removes. (Not measured: ``psi_target_mode`` is refused.)
* ``representation_pretrain_steps`` (the cheapest lever): score-matching updates on the warm-up transitions before
  the first critic update. Off by default: 1 000 pre-training updates changed nothing measurable on Pendulum-v1
  (−147.2 against −146.4).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch as th
from gymnasium import spaces
from sb3_contrib import CrossQ
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, PyTorchObs, ReplayBufferSamples, Schedule
from typing_extensions import Unpack

from sb3_diffrep.common.algorithm import DiffRepAlgorithm, StepInputs
from sb3_diffrep.common.policies import DiffRepRepresentation
from sb3_diffrep.common.settings import DiffRepKwargs
from sb3_diffrep.common.validation import check_bool, check_positive_int
from sb3_diffrep.diffrep_crossq.policies import DiffRepCrossQCritic, DiffRepCrossQPolicy, MlpPolicy, check_observation_space

#: Diff-SR settings of DiffRepSAC that DiffRepCrossQ fixes, with the value it uses (its
#: :attr:`~DiffRepCrossQ.setting_defaults`; another value is refused, :data:`UNSUPPORTED_SETTINGS`).
FIXED_SETTINGS: dict[str, Any] = dict(
    psi_target_mode="online",
    psi_tau=None,
    ortho_coef=0.0,
    ucb_coef=0.0,
    critic_loss_coef=0.5,
    temperature_loss="log_alpha",
)

#: DiffRepSAC arguments that DiffRepCrossQ refuses (unless given the value it uses), and why
#: (:attr:`DiffRepCrossQ.unsupported_settings`).
UNSUPPORTED_SETTINGS: dict[str, tuple[Any, str]] = {
    "tau": (None, "CrossQ has no target networks (no Polyak update)"),
    "target_update_interval": (None, "CrossQ has no target networks"),
    "psi_target_mode": ("online", "CrossQ has no target networks: ψ is online for every critic and actor feature"),
    "psi_tau": (None, "ψ has no Polyak copy (psi_target_mode='online' only)"),
    "encoder_tau": (None, "image observations are not supported (CrossQ has MlpPolicy only)"),
    "variant": (None, "the reference configurations are SAC/TD3 setups; pass the Diff-SR settings one by one"),
    "ucb_coef": (0.0, "the UCB bonus is not implemented for DiffRepCrossQ"),
    "ucb_regularization": (None, "the UCB bonus is not implemented for DiffRepCrossQ"),
    "ucb_momentum": (None, "the UCB bonus is not implemented for DiffRepCrossQ"),
    "ucb_update_interval": (None, "the UCB bonus is not implemented for DiffRepCrossQ"),
    "ortho_coef": (0.0, "the orthonormality regulariser is not implemented for DiffRepCrossQ"),
    "critic_loss_coef": (0.5, "the critic loss is CrossQ's 0.5·Σ_k MSE"),
    "temperature_loss": ("log_alpha", "the temperature loss is CrossQ's −log α·(log π + H̄)"),
}


class DiffRepCrossQ(DiffRepAlgorithm, CrossQ):
    """
    Diffusion Spectral Representation (Diff-SR) with CrossQ.

    CrossQ's critic design on Diff-SR features: each Q head is CrossQ's batch-renormalised MLP on the random Fourier
    features of a representation ψ(s, a), ``Q_k(s,a) = MLP_k^BRN(RFF_k(ψ(s,a)))``, and ψ is learned by denoising score
    matching of the next state with the factorised score ``ψ(s,a)ᵀ ζ(s̃′, β)``, as in ``DiffRepSAC``. There are no
    target networks (neither for the heads nor for ψ): the current pairs ``(s, a)`` and the next pairs
    ``(s′, a′ ~ π(·|s′))`` go through ψ and the heads in one forward pass, so that the BatchRenorm layers normalise
    with the statistics of both; the next-state Q values are detached.
    Per gradient step (:meth:`train`): ``representation_updates`` representation updates, each on a fresh minibatch
    (paper Algorithm 1, line 2); then, on the last of those minibatches, CrossQ's critic update; every
    ``policy_delay``-th step CrossQ's temperature and actor updates.

    Papers: Shribak et al., "Diffusion Spectral Representation for Reinforcement Learning", NeurIPS 2024,
    https://arxiv.org/abs/2406.16121; Bhatt et al., "CrossQ: Batch Normalization in Deep Reinforcement Learning for
    Greater Sample Efficiency and Simplicity", ICLR 2024, https://openreview.net/forum?id=PczQtTsTIX.
    Reference code: sb3-contrib's ``CrossQ`` (this class subclasses it) and https://github.com/haotiansun14/rl-rep.

    :param policy: The policy model to use: ``"MlpPolicy"`` (vector or discrete observations) or a
        ``DiffRepCrossQPolicy`` subclass
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param learning_rate: Learning rate of actor, critic and temperature (float or schedule); CrossQ's 1e-3
    :param buffer_size: Size of the replay buffer
    :param learning_starts: How many steps of the model to collect transitions for before learning starts
    :param batch_size: Minibatch size for each gradient update (representation and actor-critic)
    :param gamma: The discount factor
    :param train_freq: Update the model every ``train_freq`` steps (int or ``(n, "step" | "episode")``)
    :param gradient_steps: How many gradient steps to do after each rollout (-1: as many as env steps collected)
    :param action_noise: The action noise type (None by default)
    :param replay_buffer_class: Replay buffer class to use (None: selected automatically)
    :param replay_buffer_kwargs: Keyword arguments to pass to the replay buffer on creation
    :param optimize_memory_usage: Enable a memory-efficient variant of the replay buffer
    :param n_steps: n-step returns for the critic's target when > 1; the score model learns from one-step
        transitions of the same samples (see ``DiffRepSAC``)
    :param ent_coef: Entropy regularization coefficient (``"auto"``, ``"auto_<init>"`` or a float)
    :param target_entropy: Target entropy when learning ``ent_coef`` (``"auto"``: ``-dim(A)``)
    :param policy_delay: Update the actor and the temperature every ``policy_delay`` gradient steps, counted over the
        run (CrossQ's count); the representation and the critic update at every step. CrossQ's default 3
    :param use_sde: Whether to use generalized State Dependent Exploration (gSDE)
    :param sde_sample_freq: Sample a new noise matrix every n steps when using gSDE (-1: once per rollout)
    :param use_sde_at_warmup: Whether to use gSDE instead of uniform sampling during the warm up phase
    :param representation_updates: Representation (score-matching) updates per gradient step, each on a fresh minibatch
        (int >= 0; 0 freezes ψ). Default 1, as ``DiffRepSAC``
    :param representation_interval: Run the ``representation_updates`` representation updates only every this many gradient
        steps, counted over the run. Default 1
    :param representation_lr: Learning rate of ψ, the score head and the reward head (float or schedule). Default 3e-4
    :param representation_pretrain_steps: Score-matching updates of ψ (and of the score and reward heads) on the
        warm-up transitions, each on a fresh minibatch, before the first critic update (at the model's first gradient
        step only: a loaded or resumed model does not pre-train again). Default 0
    :param noise_schedule: ``"beta_cdf"``, ``"vp"``, ``"linear"`` or ``"cosine"``. Default ``"beta_cdf"``
    :param n_noise_levels: Number of noise levels of the schedule. Default 1000
    :param noise_scale: Scale σ of the perturbation noise. Default 0.449
    :param score_target: ``"score"`` or ``"epsilon"``. Default ``"score"``
    :param reward_coef: Weight of the reward-prediction loss on ψ (0 disables the head). Default 0.1
    :param critic_trains_psi: Whether the critic loss also trains ψ (through the joint forward pass; ψ's optimizer,
        the representation's, then takes a second step per gradient step). Default False: ψ is trained by score
        matching only
    :param exploration_epsilon: Probability of replacing the policy's action by a uniformly random one after
        ``learning_starts``. Default 0
    :param check_finite: Raise a ``ValueError`` naming the quantity and the step when what the replay buffer would
        store or a loss is NaN or infinite (see ``DiffRepSAC``)
    :param stats_window_size: Window size for the rollout logging
    :param tensorboard_log: The log location for tensorboard (if None, no logging)
    :param policy_kwargs: Additional arguments to be passed to the policy on creation (see ``DiffRepCrossQPolicy``:
        ``psi_batch_norm``, the network widths, the BatchRenorm settings)
    :param verbose: Verbosity level: 0 no output, 1 info, 2 debug
    :param seed: Seed for the pseudo random generators
    :param device: Device (cpu, cuda, ...) on which the code should be run
    :param _init_setup_model: Whether or not to build the network at the creation of the instance
    :param diffrep_kwargs: The Diff-SR settings above (``representation_updates`` to ``exploration_epsilon``), keyword
        arguments declared once by :class:`~sb3_diffrep.common.settings.DiffRepKwargs`. DiffRepSAC's arguments that
        have no meaning here (``tau``, ``target_update_interval``, ``psi_target_mode`` other than ``"online"``,
        ``psi_tau``, ``variant``, the UCB bonus, ...) raise a ``ValueError`` that names the argument and says why
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": MlpPolicy}
    policy: DiffRepCrossQPolicy
    critic: DiffRepCrossQCritic  # type: ignore[assignment]
    representation: DiffRepRepresentation
    unsupported_settings: ClassVar[dict[str, tuple[Any, str]]] = UNSUPPORTED_SETTINGS
    setting_defaults: ClassVar[dict[str, Any]] = FIXED_SETTINGS
    # Fixed (FIXED_SETTINGS): CrossQ's critic loss 0.5·Σ_k MSE and temperature loss −log α·(log π + H̄).
    critic_loss_coef = FIXED_SETTINGS["critic_loss_coef"]
    temperature_loss = FIXED_SETTINGS["temperature_loss"]

    def __init__(
        self,
        policy: str | type[DiffRepCrossQPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 1e-3,
        buffer_size: int = 1_000_000,
        learning_starts: int = 100,
        batch_size: int = 256,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        action_noise: ActionNoise | None = None,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        n_steps: int = 1,
        ent_coef: str | float = "auto",
        target_entropy: str | float = "auto",
        policy_delay: int = 3,
        use_sde: bool = False,
        sde_sample_freq: int = -1,
        use_sde_at_warmup: bool = False,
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
        # The user called this constructor, which called _resolve_settings (FIXED_SETTINGS: setting_defaults).
        settings, policy_kwargs = self._resolve_settings(None, diffrep_kwargs, policy_kwargs, stacklevel=3)
        # The algorithm reads these two (ψ is always online; the critic step routes the critic loss's gradient to ψ).
        del policy_kwargs["psi_target_mode"], policy_kwargs["critic_trains_psi"]
        check_bool("critic_trains_psi", settings.critic_trains_psi)  # DiffRepSAC's policy checks it; this one has none
        checked_env = self._checked_env(policy, env, verbose)
        if isinstance(policy_delay, bool) or not isinstance(policy_delay, int | np.integer) or policy_delay < 1:
            raise ValueError(f"policy_delay must be an int >= 1 (1: the actor updates at every step), got {policy_delay!r}")
        check_positive_int("batch_size", batch_size)
        super().__init__(
            policy,
            checked_env,  # type: ignore[arg-type]  # None: a model being loaded (as SB3 passes it)
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            gamma=gamma,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            action_noise=action_noise,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            n_steps=n_steps,
            ent_coef=ent_coef,
            target_entropy=target_entropy,
            policy_delay=policy_delay,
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
        self._store_settings(settings, check_finite)
        if _init_setup_model:
            self._setup_model()

    def _check_policy(self, policy: Any) -> None:
        """A policy name other than ``"MlpPolicy"`` is refused here (images and ``Dict`` observations: DiffRepSAC)."""
        if isinstance(policy, str) and policy not in self.policy_aliases:
            raise ValueError(
                f"DiffRepCrossQ supports policy='MlpPolicy' only (as CrossQ; vector and discrete observations), got "
                f"policy={policy!r}; for images or Dict observations use DiffRepSAC"
            )
        super()._check_policy(policy)

    def _check_spaces(self, observation_space: spaces.Space, action_space: spaces.Space) -> None:
        """Non-``Box`` actions, and the observations its ``MlpPolicy`` cannot read (images, ``Dict``)."""
        super()._check_spaces(observation_space, action_space)
        check_observation_space(observation_space)

    def _step_inputs(self, replay_data: ReplayBufferSamples, logs: dict[str, list[float]], step: int) -> StepInputs:
        """α of this step (before its temperature update, as in CrossQ), detached from log α."""
        return StepInputs(self._ent_coef(logs))

    def _actor_due(self, step: int) -> bool:
        """Every ``policy_delay``-th gradient step (CrossQ's count: its ``_n_updates`` after the increment)."""
        return (step + 1) % self.policy_delay == 0

    def _critic_step(
        self, replay_data: ReplayBufferSamples, ent_coef: th.Tensor | None, logs: dict[str, list[float]], step: int
    ) -> None:
        """
        CrossQ's critic update on ψ: ``(s, a)`` and ``(s′, a′ ~ π(·|s′))`` through ψ and the heads in one forward pass
        with the BatchRenorm layers in training mode (their statistics are those of both halves), regressed on the
        soft Bellman target ``r + γ(1 − d)(min_k Q_k(ψ(s′,a′)) − α log π(a′|s′))`` with the next-state half detached.
        ψ runs without gradient unless ``critic_trains_psi``.

        :param replay_data: The minibatch
        :param ent_coef: α
        :param logs: Where to append the loss
        :param step: Gradient step (over the run), for error messages
        """
        assert ent_coef is not None
        discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma
        batch_size = replay_data.actions.shape[0]
        with th.no_grad():
            self.actor.set_bn_training_mode(False)
            next_actions, next_log_prob = self._actor_action_log_prob(replay_data.next_observations, step)
        all_observations = th.cat([replay_data.observations, replay_data.next_observations])
        all_actions = th.cat([replay_data.actions, next_actions])
        with th.set_grad_enabled(self.critic_trains_psi):
            all_psi = self.critic.psi(all_observations, all_actions)
        self.critic.set_bn_training_mode(True)
        all_q_values = th.cat(self.critic.q_values(all_psi), dim=1)
        self.critic.set_bn_training_mode(False)
        current_q_values, next_q_values = th.split(all_q_values, batch_size, dim=0)
        with th.no_grad():
            next_q_values, _ = th.min(next_q_values.detach(), dim=1, keepdim=True)
            next_q_values = next_q_values - ent_coef * next_log_prob.reshape(-1, 1)
            target_q_values = replay_data.rewards + (1 - replay_data.dones) * discounts * next_q_values
        critic_loss = self._q_loss(current_q_values.T[..., None], target_q_values)  # CrossQ's 0.5·Σ_k MSE
        logs["critic_loss"].append(self._check_loss("critic_loss", critic_loss.item(), step))
        self._apply_critic_loss(critic_loss)

    def _actor_step(self, observations: PyTorchObs, inputs: StepInputs, logs: dict[str, list[float]], step: int) -> None:
        """
        CrossQ's temperature and actor updates: ``a_π ~ π(·|s)`` with the actor's BatchRenorm layers in training mode,
        ``J(α) = −E[log α · (log π + H̄)]``, then ``J(π) = E[α log π − min_k Q_k(ψ(s, a_π))]`` with the critic's
        BatchRenorm layers in eval mode; ψ and the heads are frozen for this backward pass (only the actor is stepped).

        :param observations: s of the minibatch
        :param inputs: α of this step
        :param logs: Where to append the losses
        :param step: Gradient step (over the run), for error messages
        """
        assert inputs.ent_coef is not None
        self.actor.set_bn_training_mode(True)
        actions_pi, log_prob = self._actor_action_log_prob(observations, step)
        log_prob = log_prob.reshape(-1, 1)
        self.actor.set_bn_training_mode(False)
        self._temperature_step(log_prob, logs, step)
        self.critic.set_bn_training_mode(False)
        self._soft_actor_update(observations, actions_pi, log_prob, inputs.ent_coef, logs, step)
