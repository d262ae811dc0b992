"""Policy of DiffRepCrossQ: CrossQ's actor, the Diff-SR representation (ψ, ζ/ν, reward head) and batch-renormalised
RFF Q heads on ψ."""

from __future__ import annotations

import copy
from functools import partial
from typing import Any

import torch as th
from gymnasium import spaces
from sb3_contrib.common.torch_layers import BatchRenorm1d
from sb3_contrib.crossq.policies import CrossQPolicy
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor, get_actor_critic_arch
from stable_baselines3.common.type_aliases import Schedule
from torch import nn
from typing_extensions import Unpack

from sb3_diffrep.common.diffusion_targets import DiffusionTarget
from sb3_diffrep.common.policies import (
    DiffRepRepresentation,
    PsiCritic,
    PsiNetwork,
    RepresentationOptions,
    RepresentationPolicyMixin,
)
from sb3_diffrep.common.rff import PreNormRFFHead
from sb3_diffrep.common.validation import check_arch, check_bool, check_positive_int

__all__ = ["DEFAULT_NET_ARCH", "DiffRepCrossQCritic", "DiffRepCrossQPolicy", "MlpPolicy", "check_observation_space"]

#: The actor's and the Q heads' hidden widths when ``net_arch`` is not given: CrossQ's default (its policy sets it the
#: same way), the Q heads' widths counted after the RFF layer.
DEFAULT_NET_ARCH: dict[str, list[int]] = {"pi": [256, 256], "qf": [1024, 1024]}


def check_observation_space(observation_space: spaces.Space) -> spaces.Space:
    """
    :return: ``observation_space`` if ``DiffRepCrossQ``'s ``MlpPolicy`` can read it (vectors and discrete spaces);
        raise a ``ValueError`` that names it otherwise (``Dict`` and image spaces, which CrossQ does not support)
    """
    if isinstance(observation_space, spaces.Dict):
        raise ValueError(
            f"DiffRepCrossQ supports vector and discrete observations only (CrossQ has MlpPolicy only), got a Dict "
            f"observation space {observation_space}; use DiffRepSAC with MultiInputPolicy"
        )
    if is_image_space(observation_space, check_channels=False):
        raise ValueError(
            f"DiffRepCrossQ supports vector and discrete observations only (CrossQ has MlpPolicy only), got the image "
            f"observation space {observation_space}; use DiffRepSAC with CnnPolicy"
        )
    return observation_space


class DiffRepCrossQCritic(PsiCritic):
    """
    ``n_critics`` batch-renormalised RFF heads on one shared ψ: ``Q_k(s,a) = head_k(norm(ψ(s,a)))`` with
    ``head_k = RFF → (BatchRenorm1d → Linear → ReLU) × len(net_arch) → BatchRenorm1d → Linear(1)`` (CrossQ's critic
    MLP with the RFF layer in front, :class:`~sb3_diffrep.common.rff.PreNormRFFHead`) and ``norm`` a
    ``BatchRenorm1d`` on ψ's output (``psi_batch_norm``) or the identity.

    ψ is not a submodule (:class:`~sb3_diffrep.common.policies.PsiCritic`): ``critic.parameters()``,
    the critic optimizer and ``set_bn_training_mode`` cover the heads (and the ψ normalisation) only.

    :param observation_space: Observation space
    :param action_space: Action space
    :param psi: The ψ network the heads read (held by reference)
    :param n_critics: Number of Q heads
    :param rff_dim: Number of RFF frequencies per head
    :param net_arch: Hidden widths after the RFF layer
    :param rff_kind: ``"sin"`` or ``"sincos"``
    :param activation_fn: Activation of the hidden layers
    :param psi_batch_norm: Whether ψ's output is batch-renormalised before the RFF layers
    :param batch_norm_momentum: Rate of the running statistics of the BatchRenorm layers
    :param batch_norm_eps: Added to the variance in the BatchRenorm layers
    :param renorm_warmup_steps: Steps during which the BatchRenorm layers normalise with the batch statistics only
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        psi: PsiNetwork,
        n_critics: int,
        rff_dim: int,
        net_arch: list[int],
        rff_kind: str = "sin",
        activation_fn: type[nn.Module] = nn.ReLU,
        psi_batch_norm: bool = False,
        batch_norm_momentum: float = 0.01,
        batch_norm_eps: float = 0.001,
        renorm_warmup_steps: int = 100_000,
    ) -> None:
        super().__init__(observation_space, action_space, psi)
        norm_layer = partial(BatchRenorm1d, momentum=batch_norm_momentum, eps=batch_norm_eps, warmup_steps=renorm_warmup_steps)
        self.psi_renorm: nn.Module = norm_layer(psi.psi_dim) if psi_batch_norm else nn.Identity()
        self.q_networks.extend(
            [
                PreNormRFFHead(psi.psi_dim, rff_dim, net_arch, norm_layer, kind=rff_kind, activation_fn=activation_fn)
                for _ in range(n_critics)
            ]
        )

    def head_input(self, psi_features: th.Tensor) -> th.Tensor:
        """
        :param psi_features: ψ(s, a), shape ``(B, d)``
        :return: ψ batch-renormalised (``psi_batch_norm``) or ψ itself
        """
        return self.psi_renorm(psi_features)

    def set_bn_training_mode(self, mode: bool) -> None:
        """
        Set the training mode of the BatchRenorm layers (in training mode they normalise with the batch statistics
        and update their running statistics), as CrossQ's critic does.

        :param mode: Whether to set the layers in training mode
        """
        for module in self.modules():
            if isinstance(module, BatchRenorm1d):
                module.train(mode)


class DiffRepCrossQPolicy(RepresentationPolicyMixin, CrossQPolicy):
    """
    Policy class for DiffRepCrossQ: CrossQ's actor (with BatchRenorm), the Diff-SR representation and
    batch-renormalised RFF Q heads on ψ (:class:`DiffRepCrossQCritic`). The representation options (``psi_dim``,
    ``psi_net_arch``, ..., ``psi_input_embedding`` below, except ``critic_net_arch`` and ``reward_net_arch``) are
    keyword arguments declared once, by :class:`~sb3_diffrep.common.policies.RepresentationOptions`.

    :param observation_space: Observation space (vector or discrete)
    :param action_space: Action space (a ``Box``)
    :param lr_schedule: Learning rate schedule of actor and critic
    :param net_arch: Hidden widths as in CrossQ: a list sets the actor and the Q heads (after their RFF layer), a dict
        ``dict(pi=[...], qf=[...])`` sets them apart; ``None``: CrossQ's ``dict(pi=[256, 256], qf=[1024, 1024])``
    :param activation_fn: Activation of the actor and of the Q heads (ReLU, as CrossQ)
    :param batch_norm: Must be True: the heads are CrossQ's batch-renormalised MLPs (and CrossQ has no target
        networks to do without them)
    :param batch_norm_momentum: Rate of the running statistics of the BatchRenorm layers
    :param batch_norm_eps: Added to the variance in the BatchRenorm layers
    :param renorm_warmup_steps: Steps during which the BatchRenorm layers normalise with the batch statistics only
    :param use_sde: Whether to use State Dependent Exploration
    :param log_std_init: Initial value for the log standard deviation
    :param use_expln: Use ``expln()`` instead of ``exp()`` for gSDE
    :param clip_mean: Clip the mean output when using gSDE
    :param features_extractor_class: Observation features extractor (the actor and ψ each get their own)
    :param features_extractor_kwargs: Keyword arguments of the features extractor
    :param normalize_images: Whether to divide image observations by 255 (images are not supported)
    :param optimizer_class: Optimizer of actor, critic and representation
    :param optimizer_kwargs: Keyword arguments of the actor and critic optimizers (``None``: CrossQ's
        ``betas=(0.5, 0.999)`` for Adam and AdamW)
    :param n_critics: Number of Q heads sharing ψ
    :param share_features_extractor: Must be False: ψ has its own features extractor
    :param psi_batch_norm: Whether ψ's output is batch-renormalised (one ``BatchRenorm1d`` shared by the Q heads)
        before the RFF layers, in addition to the BatchRenorm layers inside the heads
    :param representation_optimizer_kwargs: Keyword arguments of the representation optimizer (``None``: DiffRepSAC's,
        ``dict(fused=True)`` for Adam and AdamW, i.e. Adam's default betas: the score-matching settings measured
        with DiffRepSAC)
    :param psi_dim: Dimension ``d`` of ψ(s, a) (``None``: 256)
    :param psi_net_arch: Hidden widths of ψ
    :param score_net_arch: Hidden widths of ζ (bilinear head) or ν (energy head)
    :param critic_net_arch: Hidden widths of each Q head after the RFF layer; ``None``: from ``net_arch``
    :param rff_dim: Number of RFF frequencies of each Q head and of the reward head; ``None``: ``psi_dim``
    :param rff_kind: ``"sin"`` (2024 code) or ``"sincos"`` (2025 code)
    :param layer_norm: LayerNorm in ψ, the score head and the reward head (the Q heads use BatchRenorm)
    :param representation_activation_fn: Activation of ψ, the score head and the reward head
    :param score_model: ``"energy"`` (the library default) or ``"bilinear"``
    :param noise_embedding: How the noise level enters ζ: ``"alpha_bar"`` or ``"sinusoidal"``
    :param noise_embedding_dim: Dimension of the sinusoidal noise embedding
    :param reward_head: Whether to build the reward-prediction head on ψ (set by ``DiffRepCrossQ`` from
        ``reward_coef``)
    :param reward_net_arch: Hidden widths of the reward head after its RFF layer (DiffRepSAC's default critic width)
    :param stacked_frames: Vector observations stacked ``L`` times along the last axis: only the newest frame of the
        next observation is diffused
    :param representation_lr: Initial learning rate of the representation optimizer (set by ``DiffRepCrossQ``)
    :param psi_input_embedding: Width of separate s and a embedding towers before ψ's MLP (2025 code: 128)
    """

    algorithm_name = "DiffRepCrossQ"
    critic: DiffRepCrossQCritic  # type: ignore[assignment]
    representation: DiffRepRepresentation
    diffusion_target: DiffusionTarget

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        batch_norm: bool = True,
        batch_norm_momentum: float = 0.01,
        batch_norm_eps: float = 0.001,
        renorm_warmup_steps: int = 100_000,
        use_sde: bool = False,
        log_std_init: float = -3,
        use_expln: bool = False,
        clip_mean: float = 2.0,
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        n_critics: int = 2,
        share_features_extractor: bool = False,
        psi_batch_norm: bool = False,
        representation_optimizer_kwargs: dict[str, Any] | None = None,
        critic_net_arch: list[int] | None = None,
        reward_net_arch: list[int] | None = None,
        **representation_options: Unpack[RepresentationOptions],
    ):
        self._check_spaces(observation_space, action_space)
        if not check_bool("policy_kwargs['batch_norm']", batch_norm):
            raise ValueError(
                "policy_kwargs['batch_norm']=False is not supported: DiffRepCrossQ's Q heads are CrossQ's batch-"
                "renormalised MLPs (without target networks they need it); use DiffRepSAC for heads without it"
            )
        if check_bool("policy_kwargs['share_features_extractor']", share_features_extractor):
            raise ValueError(
                "policy_kwargs['share_features_extractor']=True is not supported: ψ has its own features extractor "
                "(trained by score matching) and the actor its own"
            )
        self.psi_batch_norm = check_bool("policy_kwargs['psi_batch_norm']", psi_batch_norm)
        if net_arch is None:
            net_arch = copy.deepcopy(DEFAULT_NET_ARCH)
        _, critic_arch = get_actor_critic_arch(net_arch)
        self.critic_net_arch = check_arch(
            "policy_kwargs['critic_net_arch']", critic_arch if critic_net_arch is None else critic_net_arch
        )
        check_positive_int("policy_kwargs['n_critics']", n_critics)
        reward_net_arch = check_arch("policy_kwargs['reward_net_arch']", [256] if reward_net_arch is None else reward_net_arch)
        self._set_representation_options(reward_net_arch=reward_net_arch, **representation_options)
        self.diffusion_target_keys = None
        if representation_optimizer_kwargs is None:
            representation_optimizer_kwargs = dict(fused=True) if optimizer_class in (th.optim.Adam, th.optim.AdamW) else {}
        self.representation_optimizer_kwargs = representation_optimizer_kwargs
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=net_arch,
            activation_fn=activation_fn,
            batch_norm=batch_norm,
            batch_norm_momentum=batch_norm_momentum,
            batch_norm_eps=batch_norm_eps,
            renorm_warmup_steps=renorm_warmup_steps,
            use_sde=use_sde,
            log_std_init=log_std_init,
            use_expln=use_expln,
            clip_mean=clip_mean,
            features_extractor_class=features_extractor_class,
            features_extractor_kwargs=features_extractor_kwargs,
            normalize_images=normalize_images,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            n_critics=n_critics,
            share_features_extractor=share_features_extractor,
        )

    def _check_spaces(self, observation_space: spaces.Space, action_space: spaces.Space) -> None:
        """Non-``Box`` actions (the mixin's check), and the observations ``MlpPolicy`` cannot read (images, ``Dict``)."""
        super()._check_spaces(observation_space, action_space)
        check_observation_space(observation_space)

    def _build(self, lr_schedule: Schedule) -> None:
        # The representation first: CrossQ's _build makes the actor, then the critic (make_critic reads ψ).
        self.representation = self.make_representation()
        self.representation.optimizer = self.make_representation_optimizer(
            self.representation, self.optimizer_class, self.representation_optimizer_kwargs
        )
        super()._build(lr_schedule)

    def make_critic(self, features_extractor: BaseFeaturesExtractor | None = None) -> DiffRepCrossQCritic:  # type: ignore[override]
        """
        :param features_extractor: Unused (ψ carries the features extractor); kept for SB3's signature
        :return: A critic with ``n_critics`` batch-renormalised RFF heads on the online ψ
        """
        return DiffRepCrossQCritic(
            self.observation_space,
            self.action_space,  # type: ignore[arg-type]
            psi=self.representation.psi,
            n_critics=int(self.critic_kwargs["n_critics"]),  # type: ignore[call-overload]
            rff_dim=self.rff_dim,
            net_arch=self.critic_net_arch,
            rff_kind=self.rff_kind,
            activation_fn=self.activation_fn,
            psi_batch_norm=self.psi_batch_norm,
            batch_norm_momentum=self.batch_norm_params["batch_norm_momentum"],
            batch_norm_eps=self.batch_norm_params["batch_norm_eps"],
            renorm_warmup_steps=int(self.batch_norm_params["renorm_warmup_steps"]),
        ).to(self.device)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            **self._representation_constructor_parameters(),
            psi_batch_norm=self.psi_batch_norm,
            representation_optimizer_kwargs=self.representation_optimizer_kwargs,
            critic_net_arch=self.critic_net_arch,
            reward_net_arch=self.reward_net_arch,
        )
        return data

    def set_training_mode(self, mode: bool) -> None:
        super().set_training_mode(mode)
        self.representation.train(mode)


MlpPolicy = DiffRepCrossQPolicy
