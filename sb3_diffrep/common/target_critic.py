"""
The core of the Diff-SR algorithms whose critic has target networks (``DiffRepSAC``, ``DiffRepTD3``):
:class:`TargetCriticAlgorithm` adds to :class:`~sb3_diffrep.common.algorithm.DiffRepAlgorithm` the critic update on
``Q_k = w_kᵀ φ_k(s,a) + b_k`` with clipped double Q against target heads (paper Algorithm 1, lines 3–4), the routing of
ψ between the critic and its target (``psi_target_mode``: the online ψ or its Polyak copy ψ̄), the optional UCB bonus
and orthonormality regulariser, and the Polyak updates of the heads, ψ̄ and the image encoder's copy behind a latent
diffusion target. An algorithm supplies the next actions of the Bellman target (:meth:`~TargetCriticAlgorithm.
_next_actions`: SAC's sample with its log-probability, TD3's smoothed target-policy action), its actor update, and
when the actor and the targets update. Its constructor (:meth:`TargetCriticAlgorithm.__init__`) is the one the
algorithms' spelled-out constructors call: it reads the Diff-SR arguments, checks the env, builds the SB3 algorithm
with the SB3 arguments it is given and stores the settings.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, cast

import torch as th
from stable_baselines3.common.type_aliases import GymEnv, PyTorchObs, ReplayBufferSamples
from stable_baselines3.common.utils import get_parameters_by_name, polyak_update

from sb3_diffrep.common.algorithm import DiffRepAlgorithm
from sb3_diffrep.common.bonus import EllipticalBonus
from sb3_diffrep.common.losses import orthonormality_regularizer
from sb3_diffrep.common.policies import DiffRepCritic, PsiNetwork, TargetCriticPolicyMixin
from sb3_diffrep.common.rff import RFFHead
from sb3_diffrep.common.settings import DiffRepSettings
from sb3_diffrep.common.validation import check_fraction, check_positive_int, check_supported

__all__ = ["TARGET_CRITIC_DEFAULTS", "TargetCriticAlgorithm"]

#: The defaults of the arguments of the critic update that are not Diff-SR settings (``DiffRepSAC``'s and
#: ``DiffRepTD3``'s signatures spell them out; a test keeps them equal): a value other than its default is one set.
TARGET_CRITIC_DEFAULTS: dict[str, Any] = dict(
    encoder_tau=0.01, ucb_regularization=1.0, ucb_momentum=0.01, ucb_update_interval=10
)
#: The UCB bonus's constants, which act only with it (``ucb_coef > 0``).
UCB_CONSTANTS = ("ucb_regularization", "ucb_momentum", "ucb_update_interval")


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
    an algorithm states its own conventions in :attr:`~sb3_diffrep.common.algorithm.DiffRepAlgorithm.setting_defaults`,
    :attr:`~sb3_diffrep.common.algorithm.DiffRepAlgorithm.variants` and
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

    def __init__(
        self,
        policy: Any,
        env: GymEnv | str | None,
        sb3_kwargs: dict[str, Any],
        *,
        variant: str | None,
        encoder_tau: float,
        ucb_regularization: float,
        ucb_momentum: float,
        ucb_update_interval: int,
        check_finite: bool,
        policy_kwargs: dict[str, Any] | None,
        verbose: int,
        _init_setup_model: bool,
        diffrep_kwargs: Mapping[str, Any],
    ) -> None:
        """
        Called by the algorithm's constructor, which names every argument: read the Diff-SR arguments
        (:meth:`~sb3_diffrep.common.algorithm.DiffRepAlgorithm._resolve_settings`), check the policy and make the env
        (:meth:`~sb3_diffrep.common.algorithm.DiffRepAlgorithm._checked_env`), build the SB3 algorithm, store the
        settings, refuse those that cannot act (:meth:`_inactive_settings`), then set up the model.

        :param policy: The policy, as SB3 takes it
        :param env: The environment, as SB3 takes it
        :param sb3_kwargs: The SB3 algorithm's other arguments (``SAC.__init__``'s, ``TD3.__init__``'s), by name
        :param variant: See ``DiffRepSAC``
        :param encoder_tau: See ``DiffRepSAC``
        :param ucb_regularization: See ``DiffRepSAC``
        :param ucb_momentum: See ``DiffRepSAC``
        :param ucb_update_interval: See ``DiffRepSAC``
        :param check_finite: See ``DiffRepSAC``
        :param policy_kwargs: See ``DiffRepSAC``
        :param verbose: See SB3
        :param _init_setup_model: Whether to build the networks now
        :param diffrep_kwargs: The algorithm's ``**diffrep_kwargs``: the Diff-SR settings
            (:class:`~sb3_diffrep.common.settings.DiffRepKwargs`), and any keyword argument its signature does not name
        """
        # The user called the algorithm's constructor, which called this.
        settings, policy_kwargs = self._resolve_settings(variant, diffrep_kwargs, policy_kwargs, stacklevel=4)
        env = self._checked_env(policy, env, verbose)
        for name in ("batch_size", "target_update_interval", "policy_delay"):  # 0: no sample, or a modulo by 0, at step 1
            if name in sb3_kwargs:
                check_positive_int(name, sb3_kwargs[name])
        sb3_init: Any = super().__init__  # the SB3 algorithm's after this core in the bases (SAC's, TD3's)
        sb3_init(policy, env, policy_kwargs=policy_kwargs, verbose=verbose, _init_setup_model=False, **sb3_kwargs)
        self.variant = variant
        self._store_target_settings(settings, check_finite, encoder_tau, ucb_regularization, ucb_momentum, ucb_update_interval)
        # The arguments set: a Diff-SR setting given (not None), a value other than the default.
        constants = dict(encoder_tau=encoder_tau, ucb_regularization=ucb_regularization, ucb_momentum=ucb_momentum)
        constants["ucb_update_interval"] = ucb_update_interval
        given = {key: value for key, value in constants.items() if value != TARGET_CRITIC_DEFAULTS[key]}
        if diffrep_kwargs.get("psi_tau") is not None:
            given["psi_tau"] = diffrep_kwargs["psi_tau"]
        check_supported(type(self).__name__, given, self._inactive_settings())
        self._given_settings = given  # checked again once built (encoder_tau), by _setup_model: also when called later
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

    def _inactive_settings(self) -> dict[str, tuple[Any, str]]:
        """
        The settings of the critic update that cannot act in this model's configuration, in the form of
        :attr:`~sb3_diffrep.common.algorithm.DiffRepAlgorithm.unsupported_settings` (refused when set, by the
        constructor): ``psi_tau`` without ψ̄, the UCB constants without the bonus and, once the policy is built,
        ``encoder_tau`` without an image input diffused through a copy of ψ's encoder.

        :return: Setting name → ``(None, why it has no effect)``
        """
        inactive: dict[str, tuple[Any, str]] = {}
        if self.psi_target_mode == "online":
            reason = "it has no effect with psi_target_mode='online' (no Polyak copy ψ̄; 'ema_next' and 'ema' make one)"
            inactive["psi_tau"] = (None, reason)
        if self.ucb_coef == 0:
            inactive.update(dict.fromkeys(UCB_CONSTANTS, (None, "it has no effect with ucb_coef=0 (the UCB bonus is off)")))
        if "_encoder_params" in self.__dict__ and not self._encoder_params:
            reason = (
                "it has no effect without an image input (CnnPolicy, or an image key of Dict observations in "
                "diffusion_target_keys): there is no copy of ψ's encoder to update"
            )
            inactive["encoder_tau"] = (None, reason)
        return inactive

    def _setup_model(self) -> None:
        super()._setup_model()
        # encoder_tau can act only with an image input, known once the policy is built; a loaded model has no
        # _given_settings (not saved): its file's settings were checked when it was made, load's overrides by load
        check_supported(type(self).__name__, getattr(self, "_given_settings", {}), self._inactive_settings())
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
