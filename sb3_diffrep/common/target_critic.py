"""
The core of the Diff-SR algorithms whose critic has target networks (``DiffRepSAC``, ``DiffRepTD3``):
:class:`TargetCriticAlgorithm` adds to :class:`~sb3_diffrep.common.algorithm.DiffRepAlgorithm` the critic update on
``Q_k = w_kᵀ φ_k(s,a) + b_k`` with clipped double Q against target heads (paper Algorithm 1, lines 3–4), the routing of
ψ between the critic and its target (``psi_target_mode``: the online ψ or its Polyak copy ψ̄), the optional UCB bonus
and orthonormality regulariser, and the Polyak updates of the heads, ψ̄ and the image encoder's copy behind a latent
diffusion target. An algorithm supplies the next actions of the Bellman target (:meth:`~TargetCriticAlgorithm.
_next_actions`: SAC's sample with its log-probability, TD3's smoothed target-policy action), its actor update, and
when the actor and the targets update. Its constructor (:meth:`TargetCriticAlgorithm.__init__`) takes the Diff-SR settings
and passes every other argument to the SB3 algorithm, so an algorithm that adds no argument of its own needs none.
"""

from __future__ import annotations

import inspect
import sys
from typing import Any, ClassVar, cast

import torch as th
from stable_baselines3.common.base_class import maybe_make_env
from stable_baselines3.common.type_aliases import GymEnv, PyTorchObs, ReplayBufferSamples
from stable_baselines3.common.utils import get_parameters_by_name, polyak_update

from sb3_diffrep.common.algorithm import DiffRepAlgorithm
from sb3_diffrep.common.bonus import EllipticalBonus
from sb3_diffrep.common.losses import orthonormality_regularizer
from sb3_diffrep.common.policies import DiffRepCritic, PsiNetwork, TargetCriticPolicyMixin
from sb3_diffrep.common.rff import RFFHead
from sb3_diffrep.common.settings import DiffRepKwargs, DiffRepSettings
from sb3_diffrep.common.validation import check_action_space, check_fraction, check_supported

__all__ = ["TargetCriticAlgorithm"]


def _concatenate_observations(first: PyTorchObs, second: PyTorchObs) -> PyTorchObs:
    """Stack two observation batches (tensors or dicts of tensors) along the batch dimension."""
    if isinstance(first, dict):
        assert isinstance(second, dict)
        return {key: th.cat([first[key], second[key]]) for key in first}
    assert isinstance(second, th.Tensor)
    return th.cat([first, second])


class TargetCriticAlgorithm(DiffRepAlgorithm):
    """
    The Diff-SR core of an SB3 algorithm with target critics (see the module docstring); its policy is a
    :class:`~sb3_diffrep.common.policies.TargetCriticPolicyMixin`. The constructor resolves and stores the settings;
    an algorithm states its own conventions in :attr:`setting_defaults`, :attr:`variants` and
    :attr:`~sb3_diffrep.common.algorithm.DiffRepAlgorithm.unsupported_settings`.

    Hooks an algorithm fills, besides :class:`~sb3_diffrep.common.algorithm.DiffRepAlgorithm`'s actor and step hooks:
    :meth:`_next_actions`.
    """

    critic: DiffRepCritic  # type: ignore[assignment]
    critic_target: DiffRepCritic
    psi_target: PsiNetwork | None
    tau: float
    gamma: float
    # The settings of the critic update (_store_target_settings)
    ortho_coef: float
    psi_target_mode: str
    psi_tau: float
    ucb_coef: float
    encoder_tau: float
    ucb_regularization: float
    ucb_momentum: float
    ucb_update_interval: int
    ucb_bonus: EllipticalBonus | None
    #: The algorithm's own defaults of Diff-SR settings, over a variant's (conventions of its base algorithm, e.g.
    #: TD3's critic loss scale 1)
    setting_defaults: ClassVar[dict[str, Any]] = {}
    #: The variants the algorithm takes (``None`` stands for the library defaults); empty: all of them
    variants: ClassVar[tuple[str | None, ...]] = ()
    #: The constructor's signature of an algorithm that has none of its own (:meth:`__init_subclass__`)
    __signature__: ClassVar[inspect.Signature | None]

    def __init_subclass__(cls, **kwargs: Any) -> None:
        """
        Give an algorithm that has no constructor of its own (``DiffRepTD3``) the signature it takes, for ``help()``,
        IDEs and the API docs: the SB3 algorithm's arguments with their defaults, then this core's keyword-only ones,
        then the Diff-SR settings (``**diffrep_kwargs``), instead of ``*args, **kwargs``.
        """
        super().__init_subclass__(**kwargs)
        if cls.__init__ is not TargetCriticAlgorithm.__init__:
            cls.__signature__ = None  # its own constructor's signature (inspect's default)
            return
        sb3_parameters = inspect.signature(super().__init__).parameters
        core_parameters = inspect.signature(TargetCriticAlgorithm.__init__).parameters.values()
        parameters = [parameter for name, parameter in sb3_parameters.items() if name != "self"]
        parameters += [p for p in core_parameters if p.kind is p.KEYWORD_ONLY and p.name not in sb3_parameters]
        settings = inspect.Parameter("diffrep_kwargs", inspect.Parameter.VAR_KEYWORD, annotation="Unpack[DiffRepKwargs]")
        cls.__signature__ = inspect.Signature([*parameters, settings])

    def __init__(
        self,
        policy: Any,
        env: GymEnv | str | None,
        *args: Any,
        variant: str | None = None,
        encoder_tau: float = 0.01,
        ucb_regularization: float = 1.0,
        ucb_momentum: float = 0.01,
        ucb_update_interval: int = 10,
        check_finite: bool = True,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        _init_setup_model: bool = True,
        **kwargs: Any,
    ) -> None:
        """
        Resolve the Diff-SR settings (:meth:`DiffRepSettings.resolve <sb3_diffrep.common.settings.DiffRepSettings.
        resolve>`), make the env (as SB3 would, for a clear error on an unsupported action space), build the SB3
        algorithm with every other argument, store the settings, then set up the model.

        :param policy: The policy, as SB3 takes it
        :param env: The environment, as SB3 takes it
        :param args: The SB3 algorithm's other positional arguments
        :param variant: See ``DiffRepSAC``
        :param encoder_tau: See ``DiffRepSAC``
        :param ucb_regularization: See ``DiffRepSAC``
        :param ucb_momentum: See ``DiffRepSAC``
        :param ucb_update_interval: See ``DiffRepSAC``
        :param check_finite: See ``DiffRepSAC``
        :param policy_kwargs: See ``DiffRepSAC``
        :param verbose: See SB3
        :param _init_setup_model: Whether to build the networks now
        :param kwargs: The Diff-SR settings (:class:`~sb3_diffrep.common.settings.DiffRepKwargs`) and the SB3
            algorithm's keyword arguments
        """
        name = type(self).__name__
        settings_given = {key: kwargs.pop(key) for key in list(kwargs) if key in DiffRepKwargs.__annotations__}
        sb3_init: Any = super().__init__  # the SB3 algorithm's after this core in the bases (SAC's, TD3's)
        accepted = inspect.signature(sb3_init).parameters
        unknown = [key for key in kwargs if key not in accepted]
        if unknown:  # before any env is made, naming this class (as Python would for its own signature)
            raise TypeError(f"{name}.__init__() got an unexpected keyword argument {unknown[0]!r}")
        # A setting given as None is the default (not given).
        check_supported(name, {k: v for k, v in settings_given.items() if v is not None}, self.unsupported_settings)
        if self.variants and variant not in self.variants:
            raise ValueError(f"{name} takes variant={' or '.join(map(repr, self.variants))}, got {variant!r}")
        # The deprecation warning of an old setting name points at the user's line, above this object's constructors.
        depth, frame = 1, sys._getframe(1)
        while frame is not None and frame.f_code.co_name == "__init__" and frame.f_locals.get("self") is self:
            depth, frame = depth + 1, frame.f_back  # type: ignore[assignment]
        del frame
        settings, policy_kwargs = DiffRepSettings.resolve(
            variant, settings_given, policy_kwargs, name, defaults=self.setting_defaults, stacklevel=2 + depth
        )
        if env is not None:
            env = maybe_make_env(env, verbose)
            check_action_space(env.action_space, name)
        sb3_init(policy, env, *args, policy_kwargs=policy_kwargs, verbose=verbose, _init_setup_model=False, **kwargs)
        self.variant = variant
        self._store_target_settings(settings, check_finite, encoder_tau, ucb_regularization, ucb_momentum, ucb_update_interval)
        if _init_setup_model:
            self._setup_model()

    def _store_target_settings(
        self,
        settings: DiffRepSettings,
        check_finite: bool,
        encoder_tau: float,
        ucb_regularization: float,
        ucb_momentum: float,
        ucb_update_interval: int,
    ) -> None:
        """
        Keep the resolved settings (those of every algorithm and those of the critic update) on the model.

        :param settings: The resolved settings
        :param check_finite: See ``DiffRepSAC``
        :param encoder_tau: See ``DiffRepSAC``
        :param ucb_regularization: See ``DiffRepSAC`` (checked by ``EllipticalBonus`` when built: ``ucb_coef > 0``)
        :param ucb_momentum: See ``DiffRepSAC``
        :param ucb_update_interval: See ``DiffRepSAC``
        """
        self._store_settings(settings, check_finite)
        self.ortho_coef = settings.ortho_coef
        self.psi_target_mode = settings.psi_target_mode
        self.psi_tau = self.tau if settings.psi_tau is None else settings.psi_tau
        self.ucb_coef = settings.ucb_coef
        self.critic_loss_coef = settings.critic_loss_coef
        self.temperature_loss = settings.temperature_loss
        self.encoder_tau = check_fraction("encoder_tau", encoder_tau)
        self.ucb_regularization = ucb_regularization
        self.ucb_momentum = ucb_momentum
        self.ucb_update_interval = ucb_update_interval
        self.ucb_bonus = None

    def _setup_model(self) -> None:
        super()._setup_model()
        self.ucb_bonus = None
        if self.ucb_coef > 0:
            self.ucb_bonus = EllipticalBonus(
                cast(RFFHead, self.critic.q_networks[0]).features_dim,
                coef=self.ucb_coef,
                regularization=self.ucb_regularization,
                momentum=self.ucb_momentum,
                update_interval=self.ucb_update_interval,
            ).to(self.device)

    def _create_aliases(self) -> None:
        super()._create_aliases()
        policy = cast(TargetCriticPolicyMixin, self.policy)
        self.psi_target = policy.psi_target
        # ψ is batched over (s, a) and (s′, a′) unless it normalises over its batch (a BatchNorm in a custom extractor).
        self._batch_psi = not any(
            isinstance(module, th.nn.modules.batchnorm._BatchNorm) for module in self.critic.psi.modules()
        )
        # Running statistics of normalisation layers are copied to their Polyak targets (τ = 1), as SB3 does.
        self._critic_stats = get_parameters_by_name(self.critic, ["running_"])
        self._critic_target_stats = get_parameters_by_name(self.critic_target, ["running_"])
        self._psi_stats = get_parameters_by_name(self.representation.psi, ["running_"])
        self._psi_target_stats = [] if self.psi_target is None else get_parameters_by_name(self.psi_target, ["running_"])
        # The Polyak copies of (parts of) ψ's encoder behind latent diffusion targets (image observations or keys).
        assert self.representation.psi.features_extractor is not None
        pairs = policy.diffusion_target.encoder_pairs(self.representation.psi.features_extractor)
        self._encoder_params = [param for online, _ in pairs for param in online.parameters()]
        self._target_encoder_params = [param for _, copied in pairs for param in copied.parameters()]
        self._encoder_stats = [stat for online, _ in pairs for stat in get_parameters_by_name(online, ["running_"])]
        self._target_encoder_stats = [stat for _, copied in pairs for stat in get_parameters_by_name(copied, ["running_"])]

    def _next_actions(self, replay_data: ReplayBufferSamples, step: int) -> tuple[th.Tensor, th.Tensor | None]:
        """
        Hook: the next actions of the Bellman target, without gradient.

        :param replay_data: The minibatch
        :param step: Gradient step (over the run), for error messages
        :return: ``(a′, log π(a′|s′))``; the log-probability is ``None`` for a deterministic policy (no entropy term)
        """
        raise NotImplementedError

    def _critic_step(
        self, replay_data: ReplayBufferSamples, ent_coef: th.Tensor | None, logs: dict[str, list[float]], step: int
    ) -> None:
        """
        Critic update: ``Q_k = w_kᵀ φ_k(s,a) + b_k`` with ``φ_k = ELU(W_k RFF_k(ψ(s,a)))`` regressed on the Bellman
        target with clipped double Q, ``r (+ UCB bonus) + γ(1 − d)(min_k Q̄_k(ψ̄(s′,a′)) [− α log π(a′|s′)])`` (the
        entropy term with a stochastic policy). ψ is stepped too, by its own optimizer, only with ``critic_trains_psi``.

        :param replay_data: The minibatch
        :param ent_coef: α (``None`` without a temperature)
        :param logs: Where to append the losses
        :param step: Gradient step (over the run), for error messages
        """
        discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma
        next_actions, next_log_prob = self._next_actions(replay_data, step)
        psi, next_psi = self._critic_psi(replay_data, next_actions)
        heads = [cast(RFFHead, q_net) for q_net in self.critic.q_networks]
        head_input = self.critic.head_input(psi)
        head_outputs = [q_net.features(head_input) for q_net in heads]
        current_q_values = [q_net.output(phi) for q_net, (phi, _) in zip(heads, head_outputs, strict=True)]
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
            if next_log_prob is not None:
                assert ent_coef is not None
                next_q_values = next_q_values - ent_coef * next_log_prob.reshape(-1, 1)
            target_q_values = rewards + (1 - replay_data.dones) * discounts * next_q_values
        critic_loss = self._q_loss(current_q_values, target_q_values)
        logs["critic_loss"].append(self._check_loss("critic_loss", critic_loss.item(), step))
        if self.ortho_coef > 0:
            ortho_loss = sum(orthonormality_regularizer(pre) for _, pre in head_outputs)
            assert isinstance(ortho_loss, th.Tensor)
            logs["ortho_loss"].append(self._check_loss("ortho_loss", ortho_loss.item(), step))
            critic_loss = critic_loss + self.ortho_coef * ortho_loss
        self._apply_critic_loss(critic_loss)

    def _critic_psi(self, replay_data: ReplayBufferSamples, next_actions: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """
        ψ features of the critic's current pairs ``(s, a)`` and of the target's next pairs ``(s′, a′)``.

        When both are read from the same network without gradient (``psi_target_mode="online"``, the critic not
        training ψ), the two batches go through ψ in one forward pass (equal to two passes up to floating-point
        rounding; not done when ψ contains BatchNorm, whose statistics would mix the batches).

        :param replay_data: The minibatch
        :param next_actions: ``a′``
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

    def _update_targets(self) -> None:
        """
        Polyak updates: the critic heads' target (``tau``), ψ̄ (``psi_tau``), the image encoder's copy behind the
        latent diffusion target (``encoder_tau``); running statistics of normalisation layers are copied (τ = 1).
        """
        polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
        polyak_update(self._critic_stats, self._critic_target_stats, 1.0)
        if self.psi_target is not None:
            polyak_update(self.representation.psi.parameters(), self.psi_target.parameters(), self.psi_tau)
            polyak_update(self._psi_stats, self._psi_target_stats, 1.0)
        if self._encoder_params:
            polyak_update(self._encoder_params, self._target_encoder_params, self.encoder_tau)
            polyak_update(self._encoder_stats, self._target_encoder_stats, 1.0)

    def _excluded_save_params(self) -> list[str]:
        return [
            *super()._excluded_save_params(),
            "psi_target",
            "ucb_bonus",
            "_critic_stats",
            "_critic_target_stats",
            "_psi_stats",
            "_psi_target_stats",
            "_encoder_stats",
            "_target_encoder_stats",
            "_encoder_params",
            "_target_encoder_params",
        ]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, saved_pytorch_variables = super()._get_torch_save_params()
        if self.ucb_bonus is not None:
            state_dicts.append("ucb_bonus")
        return state_dicts, saved_pytorch_variables
