"""
The core every Diff-SR algorithm shares: :class:`DiffRepAlgorithm`, the base to put before an SB3 off-policy algorithm
(``class DiffRepSAC(DiffRepAlgorithm, SAC)``). It holds the Diff-SR settings (resolved once by
:class:`~sb3_diffrep.common.settings.DiffRepSettings`), owns the :class:`~sb3_diffrep.common.representation_learner.
RepresentationLearner`, and runs the gradient step of paper Algorithm 1 as a template (:meth:`DiffRepAlgorithm.train`):

1. the representation update (``representation_updates`` score-matching updates on fresh minibatches, line 2);
2. what the actor-critic update needs before the critic (:meth:`~DiffRepAlgorithm._step_inputs`: SAC's action sample
   and temperature update, CrossQ's temperature);
3. the critic update on ``Q = wᵀφ`` (:meth:`~DiffRepAlgorithm._critic_step`, lines 3–5: how the critic forms Q and its
   target is the algorithm's);
4. the actor update when it is due (:meth:`~DiffRepAlgorithm._actor_step`, ``_actor_due``);
5. the target updates when they are due (``_update_targets``, ``_targets_due``).

An algorithm fills the hooks of steps 2–5 and builds its policy; the shared pieces of those steps (the critic
optimizer step that routes the critic loss into ψ with ``critic_trains_psi``, SAC's temperature and actor losses
through the frozen critic) are methods here. So are the two steps of every constructor before SB3's: reading the
Diff-SR keyword arguments (:meth:`DiffRepAlgorithm._resolve_settings`) and checking the policy and the env
(:meth:`DiffRepAlgorithm._checked_env`). Besides: the finite checks of what reaches the replay buffer and the
optimizers, ε-greedy exploration, the frame-stack detection for the diffusion target, loading with an env id, and
sampling the learned one-step model (``sample_next_observations``).
"""

from __future__ import annotations

import dataclasses
import io
import math
import pathlib
from collections import defaultdict
from collections.abc import Callable, Iterable, Iterator, Mapping
from contextlib import contextmanager
from typing import Any, ClassVar, TypeVar, cast

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm, maybe_make_env
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, PyTorchObs, ReplayBufferSamples, Schedule
from stable_baselines3.common.vec_env import VecFrameStack, unwrap_vec_wrapper
from torch.nn import functional as F

from sb3_diffrep.common import model_sampling
from sb3_diffrep.common.buffers import read_one_step, sample_as
from sb3_diffrep.common.noise_schedules import NoiseSchedule
from sb3_diffrep.common.policies import DiffRepRepresentation, PsiCritic, RepresentationPolicyMixin, check_psi_routing
from sb3_diffrep.common.representation_learner import RepresentationLearner
from sb3_diffrep.common.save_util import saved_attributes
from sb3_diffrep.common.settings import (
    POLICY_SETTINGS,
    RENAMED_SETTINGS,
    DiffRepKwargs,
    DiffRepSettings,
    upgrade_policy_kwargs,
    upgrade_setting_names,
)
from sb3_diffrep.common.validation import check_action_space, check_bool, check_supported
from sb3_diffrep.common.variants import LIBRARY_DEFAULTS

__all__ = ["DiffRepAlgorithm", "FiniteCheckingBuffer", "StepInputs", "frozen"]

SelfDiffRepAlgorithm = TypeVar("SelfDiffRepAlgorithm", bound="DiffRepAlgorithm")


def _positive(value: Any) -> bool | None:
    """:return: Whether a number is > 0 (``None`` for anything else: its validation names it)"""
    return value > 0 if isinstance(value, int | float) and not isinstance(value, bool) else None


#: The settings that decide which modules a model is built with, each with the test that a load override of it needs
#: the saved model's modules (saved value, given value -> bool) and what it decides: ``load`` refuses the others, whose
#: saved parameters would not fit (or would sit unused) in the modules they ask for.
BUILT_SETTINGS: dict[str, tuple[Callable[[Any, Any], bool], str]] = {
    "variant": (lambda saved, given: saved == given, "every setting at construction (override the settings themselves)"),
    "psi_target_mode": (lambda saved, given: saved == given, "whether the critic holds a Polyak copy ψ̄ of ψ"),
    "ucb_coef": (
        lambda saved, given: _positive(saved) == _positive(given) or _positive(given) is None,
        "whether the critic has the UCB bonus (ucb_coef > 0)",
    ),
    "reward_coef": (
        lambda saved, given: bool(_positive(saved) or not _positive(given)),
        "whether the reward head is built (reward_coef > 0)",
    ),
}


@contextmanager
def frozen(modules: list[th.nn.Module]) -> Iterator[None]:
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


@dataclasses.dataclass
class StepInputs:
    """
    What one gradient step's critic and actor updates share, from :meth:`DiffRepAlgorithm._step_inputs`.

    :param ent_coef: SAC's temperature α of this step, detached (``None`` without one, e.g. TD3)
    :param actions_pi: ``a_π ~ π(·|s)`` of the minibatch, with gradient (SAC samples it before the critic update)
    :param log_prob: ``log π(a_π|s)``, shape ``(B, 1)``
    """

    ent_coef: th.Tensor | None = None
    actions_pi: th.Tensor | None = None
    log_prob: th.Tensor | None = None


def declaring_algorithms(policy_class: type) -> list[str]:
    """
    :param policy_class: A policy class (e.g. the one a saved model names)
    :return: The names of the algorithms (the subclasses of SB3's ``BaseAlgorithm`` imported so far) that list it, or
        else its nearest base class that one lists, among their own ``policy_aliases``: the algorithms it belongs to
    """
    algorithms, pending = [], [BaseAlgorithm]
    while pending:
        algorithm = pending.pop()
        pending.extend(algorithm.__subclasses__())
        algorithms.append(algorithm)
    for base in policy_class.__mro__:
        names = sorted(
            {algorithm.__name__ for algorithm in algorithms if base in vars(algorithm).get("policy_aliases", {}).values()}
        )
        if names:
            return names
    return []


class FiniteCheckingBuffer:
    """
    Stands in for the replay buffer in SB3's ``_store_transition``: checks that what ``add`` is about to store
    (observation, next observation — the terminal observation for an episode that ended — and reward, all
    un-normalised as stored) is finite, then forwards the call.

    :param buffer: The replay buffer
    :param env_step: The model's env step, for the error message
    """

    def __init__(self, buffer: ReplayBuffer, env_step: int) -> None:
        self.buffer, self.env_step = buffer, env_step

    def add(self, obs: Any, next_obs: Any, action: np.ndarray, reward: np.ndarray, done: np.ndarray, infos: Any) -> None:
        observations = [("observation", obs), ("next observation", next_obs)]
        for name, values in [*observations, ("reward", reward)]:
            for key, array in values.items() if isinstance(values, dict) else [(None, values)]:
                self._check(name if key is None else f"{name}[{key!r}]", np.asarray(array), done)
        self.buffer.add(obs, next_obs, action, reward, done, infos)

    def _check(self, name: str, values: np.ndarray, done: np.ndarray) -> None:
        finite = np.isfinite(values)
        if finite.all():
            return
        env_indices = np.flatnonzero(~finite.reshape(finite.shape[0], -1).all(axis=1)).tolist()
        ended = name.startswith("next") and bool(np.asarray(done)[env_indices].any())
        terminal = " (the episode ended: infos[i]['terminal_observation'])" if ended else ""
        raise ValueError(
            f"Non-finite {name}{terminal} from the environment at env step {self.env_step} (env index "
            f"{env_indices}): {values[env_indices[0]]!r}; it was not stored in the replay buffer. Pass "
            f"check_finite=False to store it anyway"
        )


class DiffRepAlgorithm(OffPolicyAlgorithm):
    """
    The Diff-SR core of an SB3 off-policy algorithm (see the module docstring). Put it before the SB3 algorithm in the
    bases; the algorithm's constructor resolves its settings with :meth:`DiffRepSettings.resolve
    <sb3_diffrep.common.settings.DiffRepSettings.resolve>` and stores them with :meth:`_store_settings`, and its policy
    holds ``representation`` (ψ, the score head, the reward head and their optimizer), ``diffusion_target`` and a
    :class:`~sb3_diffrep.common.policies.PsiCritic` ``critic``.

    Hooks an algorithm fills: :meth:`_step_inputs`, :meth:`_critic_step`, :meth:`_actor_step`, :meth:`_actor_due`,
    :meth:`_targets_due` and :meth:`_update_targets`.
    """

    # The Diff-SR settings every algorithm takes (DiffRepSettings; see DiffRepSAC for their meaning), saved with the
    # model (_store_settings).
    representation_updates: int
    representation_interval: int
    representation_lr: float | Schedule
    representation_pretrain_steps: int
    noise_schedule: str
    n_noise_levels: int
    noise_scale: float
    score_target: str
    reward_coef: float
    critic_trains_psi: bool
    exploration_epsilon: float
    check_finite: bool
    #: Arguments the algorithm does not take (Diff-SR settings, or its SB3 base's that have no meaning for it), each
    #: with the only value it accepts (``None``: none) and why; the constructor refuses them
    #: (:func:`~sb3_diffrep.common.validation.check_supported`, in :meth:`_resolve_settings`). The one rule for an
    #: argument that cannot act: it is refused with a ``ValueError`` naming it and why, whether no configuration of the
    #: algorithm uses it (this table) or the configuration given leaves it nothing to act on (``TargetCriticAlgorithm``'s
    #: ``_inactive_settings``: ``psi_tau`` without ψ̄, ``encoder_tau`` without an image input, the UCB constants without
    #: the bonus). Only arguments set (a value other than the default) are refused: never a default, a variant's value,
    #: or a loaded model's
    unsupported_settings: ClassVar[dict[str, tuple[Any, str]]] = {}
    #: The algorithm's own defaults of Diff-SR settings, over a variant's (conventions of its base algorithm, e.g.
    #: TD3's critic loss scale 1, or the values an algorithm fixes, e.g. CrossQ's)
    setting_defaults: ClassVar[dict[str, Any]] = {}
    #: The variants the algorithm takes (``None`` stands for the library defaults); empty: all of them
    variants: ClassVar[tuple[str | None, ...]] = ()
    # Read by the shared pieces of the actor-critic update; the algorithm sets them (a setting or a constant).
    critic_loss_coef: float
    temperature_loss: str
    # Built by _setup_model (not saved).
    representation: DiffRepRepresentation
    representation_learner: RepresentationLearner
    diffusion_schedule: NoiseSchedule
    critic: PsiCritic
    actor: Any  # the base algorithm's actor (SAC's, CrossQ's), with its ``optimizer``
    # SAC's temperature (the SAC-family algorithms set them; None for the others).
    ent_coef_optimizer: th.optim.Adam | None = None
    log_ent_coef: th.Tensor | None = None
    ent_coef_tensor: th.Tensor
    target_entropy: float | str

    def _store_settings(self, settings: DiffRepSettings, check_finite: bool) -> None:
        """
        Keep the resolved Diff-SR settings that every algorithm takes as attributes of the model (saved with it, as
        SB3 saves its own); an algorithm stores the settings of its own critic and actor updates itself.

        :param settings: The resolved settings
        :param check_finite: See ``DiffRepSAC``
        """
        self.representation_updates = settings.representation_updates
        self.representation_interval = settings.representation_interval
        self.representation_lr = settings.representation_lr
        self.representation_pretrain_steps = settings.representation_pretrain_steps
        self.noise_schedule = settings.noise_schedule
        self.n_noise_levels = settings.n_noise_levels
        self.noise_scale = settings.noise_scale
        self.score_target = settings.score_target
        self.reward_coef = settings.reward_coef
        self.critic_trains_psi = settings.critic_trains_psi
        self.exploration_epsilon = settings.exploration_epsilon
        self.check_finite = check_bool("check_finite", check_finite)

    # --- construction: before SB3's constructor --------------------------------------------------------------------

    def _inactive_settings(self) -> dict[str, tuple[Any, str]]:
        """
        :return: The settings this model's configuration leaves nothing to act on, in the form of
            :attr:`unsupported_settings` (none here; ``TargetCriticAlgorithm`` names its own)
        """
        return {}

    def _resolve_settings(
        self, variant: str | None, diffrep_kwargs: Mapping[str, Any], policy_kwargs: dict[str, Any] | None, stacklevel: int
    ) -> tuple[DiffRepSettings, dict[str, Any]]:
        """
        The one place where an algorithm's Diff-SR keyword arguments are read (``**diffrep_kwargs``: the keyword
        arguments its signature does not name), before any env is made. Those the algorithm refuses
        (:attr:`unsupported_settings`, given as arguments or as the ``policy_kwargs`` entries of the settings the policy
        shares) raise a ``ValueError`` saying why; the others are resolved by :meth:`DiffRepSettings.resolve
        <sb3_diffrep.common.settings.DiffRepSettings.resolve>` over :attr:`setting_defaults` (an unknown name raises a
        ``TypeError`` naming the class; an old name warns, at the user's line).

        :param variant: ``None`` (library defaults) or a variant, one of :attr:`variants` where it lists them
        :param diffrep_kwargs: The keyword arguments the signature does not name; a Diff-SR setting given as ``None`` is
            not set
        :param policy_kwargs: ``policy_kwargs`` as passed
        :param stacklevel: Frames from here to the user's call (3: the user called the algorithm's constructor, which
            called this), for the warning of a deprecated name
        :return: ``(settings, policy_kwargs)``, fully resolved
        """
        name = type(self).__name__
        shared = {key: value for key, value in (policy_kwargs or {}).items() if key in POLICY_SETTINGS}
        given = {
            key: value
            for key, value in diffrep_kwargs.items()
            if value is not None or key not in DiffRepKwargs.__annotations__
        }
        check_supported(name, {**shared, **given}, self.unsupported_settings)
        if self.variants and variant not in self.variants:
            raise ValueError(f"{name} takes variant={' or '.join(map(repr, self.variants))}, got {variant!r}")
        return DiffRepSettings.resolve(
            variant, dict(diffrep_kwargs), policy_kwargs, name, defaults=self.setting_defaults, stacklevel=stacklevel + 1
        )

    def _checked_env(self, policy: Any, env: GymEnv | str | None, verbose: int) -> GymEnv | None:
        """
        Check the policy (:meth:`_check_policy`), and make the env as SB3 would (an env id) to check its spaces
        (:meth:`_check_spaces`): errors that name the algorithm, before SB3's constructor asserts or the model is built.

        :param policy: The policy, as passed (a name, or a class: the saved one when a model is loaded)
        :param env: The env, as passed
        :param verbose: Verbosity of making the env
        :return: The env (made from its id), or ``None``
        """
        self._check_policy(policy)
        if env is None:
            return None
        env = maybe_make_env(env, verbose)
        self._check_spaces(env.observation_space, env.action_space)
        return env

    @classmethod
    def can_use_policy(cls, policy_class: type) -> bool:
        """:return: Whether ``policy_class`` is one of the algorithm's policies or a subclass of one"""
        return any(issubclass(policy_class, alias) for alias in cls.policy_aliases.values())

    def _check_policy(self, policy: Any) -> None:
        """
        Refuse a policy class that is not one the algorithm can use (:meth:`can_use_policy`), naming the algorithm it
        belongs to: also the policy of a model saved by another algorithm, which ``load`` passes here (before it would
        fail deep inside). A policy name is SB3's to check.
        """
        if not isinstance(policy, type) or self.can_use_policy(policy):
            return
        name, owners = type(self).__name__, declaring_algorithms(policy)
        aliases = list(self.policy_aliases.values())
        bases = [
            alias.__name__
            for alias in aliases
            if not any(other is not alias and issubclass(alias, other) for other in aliases)
        ]
        saved_by = " or ".join(owners)
        loaders = " or ".join(f"{owner}.load" for owner in owners)
        whose = f", the policy of {saved_by} (a model saved by {saved_by} is loaded with {loaders})" if owners else ""
        raise ValueError(
            f"{name} cannot use the policy class {policy.__module__}.{policy.__qualname__}{whose}: {name}'s policies are "
            f"{' and '.join(bases)} and {'its' if len(bases) == 1 else 'their'} subclasses"
        )

    def _check_spaces(self, observation_space: spaces.Space, action_space: spaces.Space) -> None:
        """Refuse the env's spaces that the algorithm cannot take (SB3 would assert), naming it: non-``Box`` actions."""
        check_action_space(action_space, type(self).__name__)

    # --- set-up --------------------------------------------------------------------------------------------------------

    def _setup_model(self) -> None:
        # Models saved by 0.1 kept the schedule's name apart from the (unsaved) schedule object; models saved by 0.2
        # kept the representation lr schedule on the model (the learner holds it now). The one place old names map.
        self.noise_schedule = self.__dict__.pop("noise_schedule_name", self.noise_schedule)
        for old, new in RENAMED_SETTINGS.items():  # feature_updates (0.2): the saved value wins over the default
            if old in self.__dict__:
                setattr(self, new, self.__dict__.pop(old))
        self.policy_kwargs = upgrade_policy_kwargs(self.policy_kwargs)  # feature_dim (0.1) -> psi_dim
        self.__dict__.pop("representation_lr_schedule", None)
        self._detect_frame_stack()
        super()._setup_model()
        # n_steps > 1: the critic's target takes SB3's n-step returns, the score model the one-step transitions of the
        # same samples (the buffer stores nothing more; see sb3_diffrep.common.buffers).
        hint = f"Pass n_steps={self.n_steps} without a replay_buffer_class (the n-step returns then reach the critic only)"
        read_one_step(cast(ReplayBuffer, self.replay_buffer), type(self).__name__, "its replay buffer", hint)
        self.representation_learner = RepresentationLearner(
            self.representation,
            cast(RepresentationPolicyMixin, self.policy).diffusion_target,
            noise_schedule=self.noise_schedule,
            n_noise_levels=self.n_noise_levels,
            settings=self,  # noise_scale, score_target and reward_coef, read at every update
            representation_lr=self.representation_lr,
            check=self._check_loss,
            device=self.device,
        )
        self.diffusion_schedule = self.representation_learner.schedule

    def _create_aliases(self) -> None:
        super()._create_aliases()  # type: ignore[misc]
        self.representation = cast(RepresentationPolicyMixin, self.policy).representation

    def _detect_frame_stack(self) -> None:
        """
        With vector observations stacked by ``VecFrameStack`` (the zoo's ``frame_stack``), diffuse only the newest
        frame of the next observation: set ``policy_kwargs["stacked_frames"]`` to the stack size unless given.
        Called before the policy is built.
        """
        if self.env is None or "stacked_frames" in self.policy_kwargs:
            return
        frame_stack = unwrap_vec_wrapper(self.env, VecFrameStack)
        space = self.observation_space
        vector = isinstance(space, spaces.Dict) or (isinstance(space, spaces.Box) and len(space.shape) == 1)
        if isinstance(frame_stack, VecFrameStack) and vector:
            self.policy_kwargs["stacked_frames"] = frame_stack.stacked_obs.n_stack

    # --- the gradient step (paper Algorithm 1, lines 2-5) --------------------------------------------------------------

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        """
        ``gradient_steps`` Diff-SR gradient steps (paper Algorithm 1, lines 2–5): the representation, what the
        actor-critic update needs first, the critic, the actor and the targets when they are due. Before the model's
        first step, the optional pre-training of ψ on the warm-up transitions (``representation_pretrain_steps``).

        :param gradient_steps: Number of gradient steps
        :param batch_size: Minibatch size of every update
        """
        self.policy.set_training_mode(True)
        optimizers = [self.actor.optimizer, self.critic.optimizer]
        if self.ent_coef_optimizer is not None:
            optimizers += [self.ent_coef_optimizer]
        self._update_learning_rate(optimizers)
        representation_lr = self.representation_learner.update_learning_rate(self._current_progress_remaining)

        logs: dict[str, list[float]] = defaultdict(list)
        if self._n_updates == 0:  # saved with the model: a loaded or resumed model does not pre-train again
            self.representation_learner.pretrain(self._sample, batch_size, self.representation_pretrain_steps, logs)
        for step in range(self._n_updates, self._n_updates + gradient_steps):
            replay_data = self._representation_step(batch_size, logs, step)
            if self.use_sde:
                self.actor.reset_noise()
            inputs = self._step_inputs(replay_data, logs, step)
            self._critic_step(replay_data, inputs.ent_coef, logs, step)
            if self._actor_due(step):
                self._actor_step(replay_data.observations, inputs, logs, step)
            if self._targets_due(step):
                self._update_targets()

        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/representation_lr", representation_lr)
        for key, values in logs.items():
            self.logger.record(f"train/{key}", float(np.mean(values)))

    def _sample(self, batch_size: int) -> ReplayBufferSamples:
        """:return: A minibatch of the replay buffer (normalised under ``VecNormalize``)"""
        assert self.replay_buffer is not None
        return self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)

    def _representation_step(self, batch_size: int, logs: dict[str, list[float]], step: int) -> ReplayBufferSamples:
        """
        ``representation_updates`` score-matching updates of ψ, ζ (and the reward head), each on a fresh minibatch, at every
        ``representation_interval``-th gradient step of the run (none at the others).

        :param batch_size: Minibatch size
        :param logs: Where to append the losses
        :param step: Gradient step (over the run, from 0), for the interval and error messages
        :return: The last minibatch (a fresh one when no update ran), for the actor-critic updates, as in the 2024 code
        """
        updates = self.representation_updates if step % self.representation_interval == 0 else 0
        return self.representation_learner.step(self._sample, batch_size, updates, logs, step)

    def _step_inputs(self, replay_data: ReplayBufferSamples, logs: dict[str, list[float]], step: int) -> StepInputs:
        """
        Hook: what this step's critic and actor updates share, computed before the critic update.

        :param replay_data: The minibatch
        :param logs: Where to append logged values
        :param step: Gradient step (over the run)
        :return: The inputs (none by default)
        """
        return StepInputs()

    def _critic_step(
        self, replay_data: ReplayBufferSamples, ent_coef: th.Tensor | None, logs: dict[str, list[float]], step: int
    ) -> None:
        """
        Hook: the critic update (form Q and its target, then :meth:`_apply_critic_loss`).

        :param replay_data: The minibatch
        :param ent_coef: α of this step (``None`` without a temperature)
        :param logs: Where to append the losses
        :param step: Gradient step (over the run), for error messages
        """
        raise NotImplementedError

    def _actor_due(self, step: int) -> bool:
        """Hook: whether the actor updates at gradient ``step`` (of the run); every step by default."""
        return True

    def _actor_step(self, observations: PyTorchObs, inputs: StepInputs, logs: dict[str, list[float]], step: int) -> None:
        """
        Hook: the actor update.

        :param observations: s of the minibatch
        :param inputs: This step's :meth:`_step_inputs`
        :param logs: Where to append the losses
        :param step: Gradient step (over the run), for error messages
        """
        raise NotImplementedError

    def _targets_due(self, step: int) -> bool:
        """Hook: whether the target networks update at gradient ``step`` (of the run); never by default."""
        return False

    def _update_targets(self) -> None:
        """Hook: the target updates (none by default)."""

    # --- shared pieces of the actor-critic update ----------------------------------------------------------------------

    def _q_loss(self, current_q_values: Iterable[th.Tensor], target_q_values: th.Tensor) -> th.Tensor:
        """:return: ``critic_loss_coef · Σ_k MSE(Q_k, target)``"""
        critic_loss = self.critic_loss_coef * sum(F.mse_loss(current_q, target_q_values) for current_q in current_q_values)
        assert isinstance(critic_loss, th.Tensor)
        return critic_loss

    def _apply_critic_loss(self, critic_loss: th.Tensor) -> None:
        """
        Step the critic optimizer (the Q heads) on ``critic_loss``; with ``critic_trains_psi`` also ψ's one optimizer,
        the representation's, on the gradient the loss gives ψ (it then takes a second step per gradient step).
        """
        self.critic.optimizer.zero_grad()
        if self.critic_trains_psi:
            self.representation.optimizer.zero_grad()  # grads set to None: only ψ receives one from this loss
        critic_loss.backward()
        self.critic.optimizer.step()
        if self.critic_trains_psi:
            self.representation.optimizer.step()

    def _ent_coef(self, logs: dict[str, list[float]]) -> th.Tensor:
        """:return: SAC's temperature α of this step, detached from log α (logged as ``ent_coef``)"""
        ent_coef = self.ent_coef_tensor if self.log_ent_coef is None else th.exp(self.log_ent_coef.detach())
        logs["ent_coef"].append(ent_coef.item())
        return ent_coef

    def _temperature_step(self, log_prob: th.Tensor, logs: dict[str, list[float]], step: int) -> None:
        """
        SAC's temperature update, when α is learned: ``J(α) = −E[log α · (log π + H̄)]``, or the 2024 code's
        ``E[α · (−log π − H̄)]`` with ``temperature_loss="alpha"``.

        :param log_prob: ``log π(a_π|s)`` of the minibatch, shape ``(B, 1)``
        :param logs: Where to append ``ent_coef_loss``
        :param step: Gradient step (over the run), for error messages
        """
        if self.ent_coef_optimizer is None or self.log_ent_coef is None:
            return
        assert isinstance(self.target_entropy, float)
        if self.temperature_loss == "alpha":
            ent_coef_loss = (th.exp(self.log_ent_coef) * (-log_prob - self.target_entropy).detach()).mean()
        else:
            ent_coef_loss = -(self.log_ent_coef * (log_prob + self.target_entropy).detach()).mean()
        logs["ent_coef_loss"].append(self._check_loss("ent_coef_loss", ent_coef_loss.item(), step))
        self.ent_coef_optimizer.zero_grad()
        ent_coef_loss.backward()
        self.ent_coef_optimizer.step()

    def _soft_actor_update(
        self,
        observations: PyTorchObs,
        actions_pi: th.Tensor,
        log_prob: th.Tensor,
        ent_coef: th.Tensor,
        logs: dict[str, list[float]],
        step: int,
    ) -> None:
        """
        SAC's actor update through ``Q(s, a_π(s)) = heads(ψ(s, a_π(s)))``: the gradient reaches the action through ψ,
        but only the actor is stepped, so ψ and the heads are frozen for this backward pass (SB3's SAC computes and
        discards their gradients).

        :param observations: s of the minibatch
        :param actions_pi: ``a_π ~ π(·|s)`` (with gradient)
        :param log_prob: ``log π(a_π|s)``, shape ``(B, 1)``
        :param ent_coef: α
        :param logs: Where to append the loss
        :param step: Gradient step (over the run), for error messages
        """
        with frozen([self.critic, self.critic.psi]):
            q_values_pi = th.cat(self.critic(observations, actions_pi), dim=1)
        min_qf_pi, _ = th.min(q_values_pi, dim=1, keepdim=True)
        self._apply_actor_loss((ent_coef * log_prob - min_qf_pi).mean(), logs, step)

    def _apply_actor_loss(self, actor_loss: th.Tensor, logs: dict[str, list[float]], step: int) -> None:
        """Log ``actor_loss`` (checked) and step the actor's optimizer on it."""
        logs["actor_loss"].append(self._check_loss("actor_loss", actor_loss.item(), step))
        self.actor.optimizer.zero_grad()
        actor_loss.backward()
        self.actor.optimizer.step()

    # --- checks and exploration ----------------------------------------------------------------------------------------

    def _check_loss(self, name: str, value: float, step: int) -> float:
        """Raise if a loss is not finite (when ``check_finite``); return it unchanged otherwise."""
        if self.check_finite and not math.isfinite(value):
            where = "in the representation pre-training" if step < 0 else f"at gradient step {step}"
            raise ValueError(
                f"Non-finite {name} ({value}) {where} (env step {self.num_timesteps}); no optimizer was "
                f"stepped with it. Check the observations and rewards (e.g. with VecNormalize or VecCheckNan), or lower "
                f"the learning rates"
            )
        return value

    def _actor_action_log_prob(self, observations: PyTorchObs, step: int) -> tuple[th.Tensor, th.Tensor]:
        """``actor.action_log_prob``, turning torch's distribution-argument error into one that names the step."""
        try:
            return self.actor.action_log_prob(observations)
        except ValueError as error:
            if not self.check_finite:
                raise
            raise ValueError(
                f"Non-finite actor output (the Gaussian's mean or std) at gradient step {step} (env step "
                f"{self.num_timesteps}); the actor's parameters have diverged"
            ) from error

    def _sample_action(
        self, learning_starts: int, action_noise: ActionNoise | None = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        """SB3's action sampling, plus ``exploration_epsilon``-greedy uniform actions after ``learning_starts``."""
        action, buffer_action = super()._sample_action(learning_starts, action_noise, n_envs)
        if self.exploration_epsilon > 0 and self.num_timesteps >= learning_starts:
            explore = self.action_space.np_random.random(n_envs) < self.exploration_epsilon
            if explore.any():
                random_action = np.array([self.action_space.sample() for _ in range(int(explore.sum()))])
                buffer_action = buffer_action.copy()
                buffer_action[explore] = self.policy.scale_action(random_action)
                action = self.policy.unscale_action(buffer_action)
        return action, buffer_action

    def _store_transition(
        self,
        replay_buffer: ReplayBuffer,
        buffer_action: np.ndarray,
        new_obs: np.ndarray | dict[str, np.ndarray],
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        """SB3's transition storage; with ``check_finite``, what the buffer would store is checked first."""
        if self.check_finite:
            replay_buffer = FiniteCheckingBuffer(replay_buffer, self.num_timesteps)  # type: ignore[assignment]
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)

    # s′ ~ P(·|s, a) from the learned score, for inspection (the model is the method's ``self``).
    sample_next_observations = model_sampling.sample_next_observations

    # --- learn, save and load ------------------------------------------------------------------------------------------

    def learn(
        self: SelfDiffRepAlgorithm,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str | None = None,
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfDiffRepAlgorithm:
        """
        SB3's ``learn``; ``tb_log_name`` defaults to the class name (``DiffRepSAC``, ``DiffRepCrossQ``).
        """
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=type(self).__name__ if tb_log_name is None else tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    def _excluded_save_params(self) -> list[str]:
        excluded = ["representation", "representation_learner", "diffusion_schedule", "_given_settings"]
        return [*super()._excluded_save_params(), *excluded]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, saved_pytorch_variables = super()._get_torch_save_params()
        return [*state_dicts, "representation.optimizer"], saved_pytorch_variables

    def load_replay_buffer(self, path: str | pathlib.Path | io.BufferedIOBase, truncate_last_traj: bool = True) -> None:
        """
        SB3's ``load_replay_buffer``, the loaded buffer made to sample as the model's own
        (:func:`~sb3_diffrep.common.buffers.sample_as`): the score model ``(s_{t+1}, r_t)``, the critic the returns of
        the model's ``n_steps`` and ``gamma``, e.g. from a buffer saved by SB3's ``SAC(n_steps=3)``; a ``ValueError``
        (the model's buffer kept) for a buffer that cannot.

        :param path: Path (or file object) of the pickled replay buffer
        :param truncate_last_traj: See SB3 (``HerReplayBuffer``)
        """
        own = self.replay_buffer
        super().load_replay_buffer(path, truncate_last_traj)
        assert self.replay_buffer is not None
        try:
            source = str(path) if isinstance(path, str | pathlib.Path) else "the file object"
            sample_as(self.replay_buffer, own, source, type(self).__name__)
        except ValueError:
            self.replay_buffer = own
            raise

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfDiffRepAlgorithm],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | str | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> SelfDiffRepAlgorithm:
        """
        SB3's ``load``, also accepting an env id for ``env`` (made as the constructor makes it). A model saved by
        another algorithm (its policy class not one this algorithm can use) is refused, naming the algorithm it
        belongs to, before anything is built (:meth:`_check_policy`, which the constructor calls); an override in
        ``kwargs`` that cannot act on the loaded model (:attr:`unsupported_settings`, :meth:`_inactive_settings`) is
        refused as the constructor refuses it, and so is one that would need other modules than the saved model's
        (:data:`BUILT_SETTINGS`: ``variant``, ``psi_target_mode``, the UCB bonus on or off, the reward head on); the
        overridden settings are validated as the constructor validates them.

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
        kwargs = upgrade_setting_names(kwargs, stacklevel=3)
        cls._check_load_overrides(saved_attributes(path), kwargs)
        for old, new in RENAMED_SETTINGS.items():  # over a 0.2 model's saved old name, which _setup_model maps
            if new in kwargs:
                kwargs[old] = kwargs[new]
        model = super().load(
            path,
            env=env,
            device=device,
            custom_objects=custom_objects,
            print_system_info=print_system_info,
            force_reset=force_reset,
            **kwargs,
        )
        # An override the loaded model cannot act on is refused as the constructor refuses it (e.g. psi_tau without ψ̄)
        refused = {**model.unsupported_settings, **model._inactive_settings()}
        check_supported(cls.__name__, {key: value for key, value in kwargs.items() if key in refused}, refused)
        if hasattr(model, "psi_target_mode") and ("critic_trains_psi" in kwargs or "psi_target_mode" in kwargs):
            check_psi_routing(model.psi_target_mode, model.critic_trains_psi)  # the pair, as the policy checks it
        return model

    @classmethod
    def _check_load_overrides(cls, saved: Mapping[str, Any], overrides: Mapping[str, Any]) -> None:
        """
        Before anything is built: validate the Diff-SR settings among ``load``'s overrides as the constructor does, and
        refuse one that would need other modules than the saved model's (:data:`BUILT_SETTINGS`).

        :param saved: The saved model's plain attributes (:func:`~sb3_diffrep.common.save_util.saved_attributes`)
        :param overrides: The overrides given to ``load``
        """
        names = [field.name for field in dataclasses.fields(DiffRepSettings)]
        given = {name: overrides[name] for name in names if name in overrides and overrides[name] is not None}
        if given:
            DiffRepSettings(**{**{name: LIBRARY_DEFAULTS[name] for name in names}, **given})
        if "check_finite" in overrides:
            check_bool("check_finite", overrides["check_finite"])
        for name, (same_modules, decides) in BUILT_SETTINGS.items():
            if name in overrides and name in saved and not same_modules(saved[name], overrides[name]):
                raise ValueError(
                    f"{cls.__name__}.load: {name}={overrides[name]!r} cannot be set on load: it decides {decides}, and the "
                    f"saved model was built with {name}={saved[name]!r}; build a new model to change it"
                )
