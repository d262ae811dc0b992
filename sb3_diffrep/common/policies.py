"""
The policy-side pieces every Diff-SR algorithm shares (``DiffRepSAC``, ``DiffRepCrossQ``, ``DiffRepTD3``): the
representation ψ(s, a) (:class:`PsiNetwork`), the modules trained by the representation objective
(:class:`DiffRepRepresentation`), the base of critics that read a shared ψ (:class:`PsiCritic`), the policy mixin that
checks the representation options and builds ψ, the score head and the reward head (:class:`RepresentationPolicyMixin`),
and for the algorithms whose critic has a target (SAC, TD3) the RFF critic (:class:`DiffRepCritic`) with its targets
and the optional Polyak copy ψ̄ (:class:`TargetCriticPolicyMixin`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, ClassVar, TypedDict

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BaseModel
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, create_mlp
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from stable_baselines3.common.utils import FloatSchedule
from torch import nn

from sb3_diffrep.common.diffusion_targets import DictStateTarget, DiffusionTarget, LatentTarget, make_diffusion_target
from sb3_diffrep.common.rff import RFFHead
from sb3_diffrep.common.score_heads import ScoreHead, make_score_head
from sb3_diffrep.common.settings import PSI_TARGET_MODES
from sb3_diffrep.common.validation import check_action_space, check_arch, check_bool, check_choice, check_positive_int

__all__ = [
    "DiffRepCritic",
    "DiffRepRepresentation",
    "PsiCritic",
    "PsiNetwork",
    "RepresentationOptions",
    "RepresentationPolicyMixin",
    "TargetCriticPolicyMixin",
    "check_psi_routing",
    "critic_arch",
    "default_optimizer_kwargs",
]


class RepresentationOptions(TypedDict, total=False):
    """
    The representation options of a Diff-SR policy (``policy_kwargs``), declared once; see ``DiffRepSACPolicy`` for
    their meaning. A policy that takes them as ``**representation_options`` (``DiffRepCrossQPolicy``) passes them to
    :meth:`RepresentationPolicyMixin._set_representation_options`, which gives the defaults;
    :meth:`TargetCriticPolicyMixin.__init__` takes them out of its ``**kwargs``.
    """

    psi_dim: int | None
    psi_net_arch: list[int] | None
    score_net_arch: list[int] | None
    rff_dim: int | None
    rff_kind: str
    layer_norm: bool
    representation_activation_fn: type[nn.Module]
    score_model: str
    noise_embedding: str
    noise_embedding_dim: int
    reward_head: bool
    stacked_frames: int
    representation_lr: float | Schedule
    psi_input_embedding: int | None


def default_optimizer_kwargs(
    optimizer_class: type[th.optim.Optimizer], optimizer_kwargs: dict[str, Any] | None
) -> dict[str, Any] | None:
    """:return: ``optimizer_kwargs``, or ``dict(fused=True)`` for Adam and AdamW when ``None`` (one kernel per step)"""
    if optimizer_kwargs is None and optimizer_class in (th.optim.Adam, th.optim.AdamW):
        return dict(fused=True)  # one kernel per step, not a loop over the parameters (perf-notes)
    return optimizer_kwargs


def critic_arch(critic_net_arch: list[int] | None, net_arch: list[int] | dict[str, list[int]] | None) -> list[int]:
    """
    :return: The hidden widths of each Q head after the RFF layer: ``critic_net_arch`` if given, else SAC's and TD3's
        reading of ``net_arch`` (a list: actor and critic; a dict: its ``qf`` entry), else ``[256]``
    """
    if critic_net_arch is None and isinstance(net_arch, dict) and "qf" in net_arch:
        critic_net_arch = list(net_arch["qf"])
    elif critic_net_arch is None and isinstance(net_arch, list | tuple):
        critic_net_arch = list(net_arch)
    return check_arch("policy_kwargs['critic_net_arch']", [256] if critic_net_arch is None else critic_net_arch)


def check_psi_routing(psi_target_mode: Any, critic_trains_psi: Any) -> tuple[str, bool]:
    """:return: ``(psi_target_mode, critic_trains_psi)``, checked alone and together"""
    mode = check_choice("psi_target_mode", psi_target_mode, PSI_TARGET_MODES)
    if check_bool("critic_trains_psi", critic_trains_psi) and mode == "ema":
        raise ValueError(
            "critic_trains_psi=True cannot be combined with psi_target_mode='ema' (the critic then reads the Polyak "
            "copy ψ̄, which no loss trains); use 'online' or 'ema_next'"
        )
    return mode, bool(critic_trains_psi)


class PsiNetwork(BaseModel):
    """
    The representation ψ(s, a) ∈ R^d: ``MLP(features_extractor(s) ⊕ a)``. ψ never sees the noise level.
    With ``input_embedding = e`` (2025 code), s and a first go through separate ``Linear(2e) → act → Linear(e)``
    towers: ``MLP(tower_s(features(s)) ⊕ tower_a(a))``.

    :param observation_space: Observation space
    :param action_space: Action space
    :param psi_dim: ``d``
    :param net_arch: Hidden layer widths
    :param activation_fn: Activation function
    :param layer_norm: Whether to add LayerNorm after each hidden linear layer
    :param features_extractor: Observation features extractor (owned by this network)
    :param features_dim: Output dimension of the features extractor
    :param normalize_images: Whether to divide image observations by 255
    :param input_embedding: Output width ``e`` of the separate s and a towers (``None``: no towers)
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        psi_dim: int,
        net_arch: list[int],
        activation_fn: type[nn.Module],
        layer_norm: bool,
        features_extractor: BaseFeaturesExtractor,
        features_dim: int,
        normalize_images: bool = True,
        input_embedding: int | None = None,
    ) -> None:
        super().__init__(
            observation_space, action_space, features_extractor=features_extractor, normalize_images=normalize_images
        )
        self.psi_dim = psi_dim
        action_dim = get_action_dim(action_space)
        self.state_tower: nn.Module = nn.Identity()
        self.action_tower: nn.Module = nn.Identity()
        input_dim = features_dim + action_dim
        if input_embedding is not None:
            self.state_tower = nn.Sequential(*create_mlp(features_dim, input_embedding, [2 * input_embedding], activation_fn))
            self.action_tower = nn.Sequential(*create_mlp(action_dim, input_embedding, [2 * input_embedding], activation_fn))
            input_dim = 2 * input_embedding
        layers = create_mlp(
            input_dim, psi_dim, net_arch, activation_fn, post_linear_modules=[nn.LayerNorm] if layer_norm else None
        )
        self.net = nn.Sequential(*layers)

    def forward(self, obs: PyTorchObs, actions: th.Tensor) -> th.Tensor:
        assert self.features_extractor is not None
        features = self.extract_features(obs, self.features_extractor)
        return self.net(th.cat([self.state_tower(features), self.action_tower(actions)], dim=1))


class DiffRepRepresentation(nn.Module):
    """
    Everything trained by the representation objective: ψ, the score head (ζ or ν) and the optional reward head.
    It has its own optimizer, ``representation.optimizer``, which is also the only optimizer of ψ when the critic
    trains ψ (``critic_trains_psi``).

    :param psi: The ψ network
    :param score_head: The factorised score head
    :param reward_head: Optional RFF head predicting the reward from ψ(s, a) (its own RFF layer and hidden layers;
        it shares ψ, not φ, with the Q heads)
    """

    optimizer: th.optim.Optimizer

    def __init__(self, psi: PsiNetwork, score_head: ScoreHead, reward_head: RFFHead | None = None) -> None:
        super().__init__()
        self.psi = psi
        self.score_head = score_head
        self.reward_head = reward_head


class PsiCritic(BaseModel):
    """
    Base of the critics that read one shared ψ: ``n_critics`` Q heads in ``q_networks`` (built by the subclass), each
    applied to ``head_input(ψ(s, a))``.

    ψ is *not* a submodule of the critic: it belongs to the policy's representation (or is its Polyak copy), so
    that ``critic.parameters()`` (and so ``critic.optimizer`` and a Polyak update to ``critic_target``) cover the
    heads only.

    :param observation_space: Observation space
    :param action_space: Action space
    :param psi: The ψ network the heads read (held by reference)
    """

    psi: PsiNetwork
    q_networks: nn.ModuleList

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Box, psi: PsiNetwork) -> None:
        super().__init__(observation_space, action_space, features_extractor=None)
        object.__setattr__(self, "psi", psi)  # a reference, deliberately not registered as a submodule
        self.q_networks = nn.ModuleList()  # the subclass fills it (registered first: the parameter order of the heads)

    @property
    def features_extractor(self) -> BaseFeaturesExtractor | None:  # type: ignore[override]
        """
        The features extractor of the ψ this critic reads, where SB3's ``ContinuousCritic`` has its own. For
        ``critic``: the online ψ's (ψ̄'s with ``psi_target_mode="ema"``); for ``critic_target``: ψ̄'s with
        ``"ema"``/``"ema_next"``, the online ψ's with ``"online"``. A reference, not a submodule: it is not in the
        critic's parameters, optimizer, Polyak update or state dict.
        """
        return self.psi.features_extractor

    @features_extractor.setter
    def features_extractor(self, value: BaseFeaturesExtractor | None) -> None:
        # BaseModel.__init__ assigns None; the critic has no extractor of its own to set.
        if value is not None:
            raise ValueError(f"{type(self).__name__}.features_extractor is ψ's features extractor and cannot be replaced")

    def __setattr__(self, name: str, value: Any) -> None:
        if name == "features_extractor":  # the property, not nn.Module's submodule registration
            object.__setattr__(self, name, value)
        else:
            super().__setattr__(name, value)

    def head_input(self, psi_features: th.Tensor) -> th.Tensor:
        """
        :param psi_features: ψ(s, a), shape ``(B, d)``
        :return: What every Q head reads: ψ itself here; a subclass may normalise it
        """
        return psi_features

    def q_values(self, psi_features: th.Tensor) -> tuple[th.Tensor, ...]:
        """
        :param psi_features: ψ(s, a), shape ``(B, d)``
        :return: ``n_critics`` tensors of shape ``(B, 1)``
        """
        head_input = self.head_input(psi_features)
        return tuple(q_net(head_input) for q_net in self.q_networks)

    def forward(self, obs: PyTorchObs, actions: th.Tensor) -> tuple[th.Tensor, ...]:
        return self.q_values(self.psi(obs, actions))

    def q1_forward(self, obs: PyTorchObs, actions: th.Tensor) -> th.Tensor:
        """:return: ``Q_1(s, a)``, the first head only (as SB3's ``ContinuousCritic.q1_forward``), shape ``(B, 1)``"""
        return self.q_networks[0](self.head_input(self.psi(obs, actions)))


class RepresentationPolicyMixin:
    """
    The representation side of a Diff-SR policy (``DiffRepSACPolicy``, ``DiffRepCrossQPolicy``): its options, checked
    once, the check of its spaces (:meth:`_check_spaces`) and the builders of ψ, the score head and the reward head.
    Put it before the SB3 policy in the bases.
    """

    #: The algorithm the policy is for, named by the errors of a policy built directly (``"DiffRepSAC"``)
    algorithm_name: ClassVar[str]
    # Set by SB3's BasePolicy (declared for the reader and mypy).
    observation_space: spaces.Space
    action_space: spaces.Space
    normalize_images: bool
    device: th.device
    representation: DiffRepRepresentation
    diffusion_target: DiffusionTarget
    diffusion_target_keys: list[str] | None
    make_features_extractor: Callable[[], BaseFeaturesExtractor]

    def _check_spaces(self, observation_space: spaces.Space, action_space: spaces.Space) -> None:
        """
        Refuse the spaces the policy cannot take, naming its algorithm (:attr:`algorithm_name`): the constructor's first
        step, for a policy built directly (the algorithm checks the env's spaces before, naming itself).

        :param observation_space: Observation space
        :param action_space: Action space (a ``Box``)
        """
        check_action_space(action_space, self.algorithm_name)

    def _set_representation_options(
        self,
        reward_net_arch: list[int],
        psi_dim: int | None = None,
        psi_net_arch: list[int] | None = None,
        score_net_arch: list[int] | None = None,
        rff_dim: int | None = None,
        rff_kind: str = "sin",
        layer_norm: bool = False,
        representation_activation_fn: type[nn.Module] = nn.ELU,
        score_model: str = "energy",
        noise_embedding: str = "alpha_bar",
        noise_embedding_dim: int = 32,
        reward_head: bool = False,
        stacked_frames: int = 1,
        representation_lr: float | Schedule = 3e-4,
        psi_input_embedding: int | None = None,
    ) -> None:
        """
        Check and set the representation options (:class:`RepresentationOptions`; see ``DiffRepSACPolicy`` for their
        meaning and defaults).

        :param reward_net_arch: Hidden widths of the reward head after its RFF layer
        """
        self.psi_dim = psi_dim = check_positive_int("policy_kwargs['psi_dim']", 256 if psi_dim is None else psi_dim)
        self.psi_net_arch = check_arch("policy_kwargs['psi_net_arch']", [256] if psi_net_arch is None else psi_net_arch)
        self.score_net_arch = check_arch(
            "policy_kwargs['score_net_arch']", [512] if score_net_arch is None else score_net_arch
        )
        self.rff_dim = check_positive_int("policy_kwargs['rff_dim']", psi_dim if rff_dim is None else rff_dim)
        self.rff_kind, self.layer_norm = rff_kind, check_bool("policy_kwargs['layer_norm']", layer_norm)
        self.representation_activation_fn = representation_activation_fn
        self.score_model, self.noise_embedding, self.noise_embedding_dim = score_model, noise_embedding, noise_embedding_dim
        self.reward_head = bool(reward_head)
        self.reward_net_arch = reward_net_arch
        self.stacked_frames = stacked_frames
        self.representation_lr = representation_lr
        self.psi_input_embedding = psi_input_embedding
        if psi_input_embedding is not None:
            check_positive_int("policy_kwargs['psi_input_embedding']", psi_input_embedding)

    def _representation_constructor_parameters(self) -> dict[str, Any]:
        """:return: The representation options, as the policy constructor takes them"""
        return dict(
            psi_dim=self.psi_dim,
            psi_net_arch=self.psi_net_arch,
            score_net_arch=self.score_net_arch,
            rff_dim=self.rff_dim,
            rff_kind=self.rff_kind,
            layer_norm=self.layer_norm,
            representation_activation_fn=self.representation_activation_fn,
            score_model=self.score_model,
            noise_embedding=self.noise_embedding,
            noise_embedding_dim=self.noise_embedding_dim,
            reward_head=self.reward_head,
            stacked_frames=self.stacked_frames,
            # the initial value: a schedule (the algorithm follows it) need not pickle with a policy-only save
            representation_lr=float(FloatSchedule(self.representation_lr)(1.0)),
            psi_input_embedding=self.psi_input_embedding,
        )

    def make_representation_optimizer(
        self,
        representation: DiffRepRepresentation,
        optimizer_class: type[th.optim.Optimizer],
        optimizer_kwargs: dict[str, Any],
    ) -> th.optim.Optimizer:
        """:return: The optimizer of ψ, the score head and the reward head, at the initial ``representation_lr``"""
        return optimizer_class(representation.parameters(), lr=FloatSchedule(self.representation_lr)(1.0), **optimizer_kwargs)  # type: ignore[call-arg]

    def make_psi(self) -> PsiNetwork:
        """:return: A new ψ network with its own features extractor"""
        features_extractor = self.make_features_extractor()
        return PsiNetwork(
            self.observation_space,
            self.action_space,  # type: ignore[arg-type]
            psi_dim=self.psi_dim,
            net_arch=self.psi_net_arch,
            activation_fn=self.representation_activation_fn,
            layer_norm=self.layer_norm,
            features_extractor=features_extractor,
            features_dim=features_extractor.features_dim,
            normalize_images=self.normalize_images,
            input_embedding=self.psi_input_embedding,
        ).to(self.device)

    def make_representation(self) -> DiffRepRepresentation:
        """
        Build ψ, the score head and (optionally) the reward head, and set ``self.diffusion_target`` (what the score
        head diffuses; it holds the Polyak copy of ψ's encoder for image observations).

        :return: The representation
        """
        psi = self.make_psi()
        assert psi.features_extractor is not None
        self.diffusion_target = make_diffusion_target(
            self.observation_space,
            psi.features_extractor,
            normalize_images=self.normalize_images,
            keys=self.diffusion_target_keys,
            stacked_frames=self.stacked_frames,
        ).to(self.device)
        score_head = make_score_head(
            self.score_model,
            state_dim=self.diffusion_target.output_dim,
            psi_dim=self.psi_dim,
            net_arch=self.score_net_arch,
            activation_fn=self.representation_activation_fn,
            noise_embedding=self.noise_embedding,
            noise_embedding_dim=self.noise_embedding_dim,
            layer_norm=self.layer_norm,
        )
        reward_head = None
        if self.reward_head:
            reward_head = RFFHead(
                self.psi_dim, self.rff_dim, self.reward_net_arch, kind=self.rff_kind, layer_norm=self.layer_norm
            )
        return DiffRepRepresentation(psi, score_head, reward_head).to(self.device)


class DiffRepCritic(PsiCritic):
    """
    Critic with ``n_critics`` RFF heads on one shared ψ: ``Q_k(s,a) = w_kᵀ ELU(W_k · RFF_k(ψ(s,a))) + b_k``.
    ψ is held by reference, not as a submodule (:class:`PsiCritic`).

    :param observation_space: Observation space
    :param action_space: Action space
    :param psi: The ψ network the heads read (held by reference)
    :param n_critics: Number of Q heads
    :param rff_dim: Number of RFF frequencies per head
    :param net_arch: Hidden widths after the RFF layer
    :param rff_kind: ``"sin"`` or ``"sincos"``
    :param layer_norm: Whether the heads use LayerNorm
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
        layer_norm: bool = False,
    ) -> None:
        super().__init__(observation_space, action_space, psi)
        self.q_networks.extend(
            [RFFHead(psi.psi_dim, rff_dim, net_arch, kind=rff_kind, layer_norm=layer_norm) for _ in range(n_critics)]
        )


class TargetCriticPolicyMixin(RepresentationPolicyMixin):
    """
    The critic side of a Diff-SR policy whose critic has a target (``DiffRepSACPolicy``, ``DiffRepTD3Policy``):
    :class:`DiffRepCritic` heads on ψ and their target, and the optional Polyak copy ψ̄ (``psi_target_mode``).
    Put it before the SB3 policy in the bases; its constructor takes the critic and representation options and passes
    every other argument to the SB3 policy; the policy's ``_build`` builds the actor and the representation, then calls
    :meth:`_build_critics`.
    """

    optimizer_class: type[th.optim.Optimizer]
    optimizer_kwargs: dict[str, Any]
    actor: nn.Module
    critic: DiffRepCritic
    critic_target: DiffRepCritic
    psi_target: PsiNetwork | None

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        n_critics: int = 2,
        critic_net_arch: list[int] | None = None,
        psi_target_mode: str = "online",
        critic_trains_psi: bool = False,
        diffusion_target_keys: list[str] | None = None,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        **kwargs: Any,
    ) -> None:
        """
        Check the spaces (:meth:`~RepresentationPolicyMixin._check_spaces`), check and set the critic options and the
        representation options (:class:`RepresentationOptions`, taken from ``kwargs``; see ``DiffRepSACPolicy`` for
        their meaning), then build the SB3 policy with the other arguments
        (``optimizer_kwargs`` defaulting to :func:`default_optimizer_kwargs`).

        :param observation_space: Observation space
        :param action_space: Action space
        :param lr_schedule: Learning rate schedule of the actor and the critic
        :param net_arch: The SB3 policy's ``net_arch`` (also the critic heads' widths unless ``critic_net_arch``)
        :param n_critics: Number of Q heads
        :param critic_net_arch: See ``DiffRepSACPolicy``
        :param psi_target_mode: See ``DiffRepSACPolicy``
        :param critic_trains_psi: See ``DiffRepSACPolicy``
        :param diffusion_target_keys: See ``DiffRepSACPolicy``
        :param optimizer_class: The optimizer of the actor, the critic and the representation
        :param optimizer_kwargs: Its keyword arguments
        :param kwargs: The representation options and the SB3 policy's other keyword arguments
        """
        self._check_spaces(observation_space, action_space)
        options = {key: kwargs.pop(key) for key in list(kwargs) if key in RepresentationOptions.__annotations__}
        self._set_critic_options(
            net_arch, critic_net_arch, n_critics, psi_target_mode, critic_trains_psi, diffusion_target_keys
        )
        self._set_representation_options(reward_net_arch=self.critic_net_arch, **options)
        sb3_init: Any = super().__init__  # the SB3 policy's after this mixin in the bases (SACPolicy's, TD3Policy's)
        optimizer_kwargs = default_optimizer_kwargs(optimizer_class, optimizer_kwargs)
        sb3_init(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=net_arch,
            n_critics=n_critics,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            **kwargs,
        )

    def _set_critic_options(
        self,
        net_arch: list[int] | dict[str, list[int]] | None,
        critic_net_arch: list[int] | None,
        n_critics: int,
        psi_target_mode: str,
        critic_trains_psi: bool,
        diffusion_target_keys: list[str] | None,
    ) -> None:
        """Check and set the critic options (see ``DiffRepSACPolicy`` for their meaning)."""
        self.critic_net_arch = critic_arch(critic_net_arch, net_arch)
        self.n_critics = check_positive_int("policy_kwargs['n_critics']", n_critics)
        self.psi_target_mode, self.critic_trains_psi = check_psi_routing(psi_target_mode, critic_trains_psi)
        self.diffusion_target_keys = None if diffusion_target_keys is None else list(diffusion_target_keys)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        """:return: The SB3 policy's constructor parameters and the critic options"""
        data: dict[str, Any] = super()._get_constructor_parameters()  # type: ignore[misc]
        return {**data, **self._critic_constructor_parameters()}

    def _critic_constructor_parameters(self) -> dict[str, Any]:
        """:return: The representation and critic options, as the policy constructor takes them"""
        return dict(
            **self._representation_constructor_parameters(),
            critic_net_arch=self.critic_net_arch,
            psi_target_mode=self.psi_target_mode,
            critic_trains_psi=self.critic_trains_psi,
            diffusion_target_keys=self.diffusion_target_keys,
        )

    def _build_critics(self, lr_schedule: Schedule) -> None:
        """
        The representation's optimizer, ψ̄ (unless ``psi_target_mode="online"``), the critic, its target and the
        critic optimizer, once ``self.representation`` is built. The critic optimizer steps the Q heads only; with
        ``critic_trains_psi`` the critic loss's gradient on ψ is applied by ψ's one optimizer,
        ``representation.optimizer`` (see ``DiffRepAlgorithm._apply_critic_loss``).

        :param lr_schedule: Learning rate schedule of the critic
        """
        self.representation.optimizer = self.make_representation_optimizer(
            self.representation, self.optimizer_class, self.optimizer_kwargs
        )
        if self.psi_target_mode == "online":
            self.psi_target = None
            critic_psi = target_psi = self.representation.psi
        else:
            self.psi_target = self.make_psi()
            self.psi_target.load_state_dict(self.representation.psi.state_dict())
            self.psi_target.requires_grad_(False)
            self.psi_target.set_training_mode(False)
            target_psi = self.psi_target
            critic_psi = self.psi_target if self.psi_target_mode == "ema" else self.representation.psi
        self.critic = self.make_critic(psi=critic_psi)
        self.critic_target = self.make_critic(psi=target_psi)
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.critic_target.set_training_mode(False)
        self.critic.optimizer = self.optimizer_class(  # type: ignore[call-arg]
            [{"params": list(self.critic.parameters())}], lr=lr_schedule(1), **self.optimizer_kwargs
        )

    def make_critic(
        self, features_extractor: BaseFeaturesExtractor | None = None, psi: PsiNetwork | None = None
    ) -> DiffRepCritic:
        """
        :param features_extractor: Unused (ψ carries the features extractor); kept for SB3's signature
        :param psi: The ψ network the heads read; defaults to the online ψ
        :return: A critic with ``n_critics`` RFF heads
        """
        return DiffRepCritic(
            self.observation_space,
            self.action_space,  # type: ignore[arg-type]
            psi=self.representation.psi if psi is None else psi,
            n_critics=self.n_critics,
            rff_dim=self.rff_dim,
            net_arch=self.critic_net_arch,
            rff_kind=self.rff_kind,
            layer_norm=self.layer_norm,
        ).to(self.device)

    @property
    def target_encoder(self) -> nn.Module | None:
        """
        The Polyak copy of ψ's image encoder that computes the latent diffusion target: the encoder (``CnnPolicy``), a
        ``ModuleDict`` of the copies per image key (``Dict`` observations), ``None`` without images to diffuse.
        """
        if isinstance(self.diffusion_target, LatentTarget):
            return self.diffusion_target.encoder
        if isinstance(self.diffusion_target, DictStateTarget) and self.diffusion_target.image_keys:
            return self.diffusion_target.encoders
        return None

    def set_training_mode(self, mode: bool) -> None:
        # SB3 calls this up to three times per env step (collect_rollouts, predict, train); each call walks every
        # module, so skip the walk when nothing would change.
        if all(module.training == mode for module in (self, self.actor, self.critic, self.representation)):  # type: ignore[union-attr]
            return
        super().set_training_mode(mode)  # type: ignore[misc]
        self.representation.train(mode)
