"""
The policy-side pieces every Diff-SR algorithm shares (``DiffRepSAC``, ``DiffRepCrossQ``): the representation ψ(s, a)
(:class:`PsiNetwork`), the modules trained by the representation objective (:class:`DiffRepRepresentation`), the base
of critics that read a shared ψ (:class:`PsiCritic`) and the policy mixin that checks the representation options and
builds ψ, the score head and the reward head (:class:`RepresentationPolicyMixin`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BaseModel
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, create_mlp
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from stable_baselines3.common.utils import FloatSchedule
from torch import nn

from sb3_diffrep.common.diffusion_targets import DiffusionTarget, make_diffusion_target
from sb3_diffrep.common.rff import RFFHead
from sb3_diffrep.common.score_heads import ScoreHead, make_score_head
from sb3_diffrep.common.validation import check_arch, check_positive_int

__all__ = ["DiffRepRepresentation", "PsiCritic", "PsiNetwork", "RepresentationPolicyMixin"]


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


class RepresentationPolicyMixin:
    """
    The representation side of a Diff-SR policy (``DiffRepSACPolicy``, ``DiffRepCrossQPolicy``): its options, checked
    once, and the builders of ψ, the score head and the reward head. Put it before the SB3 policy in the bases.
    """

    # Set by SB3's BasePolicy (declared for the reader and mypy).
    observation_space: spaces.Space
    action_space: spaces.Space
    normalize_images: bool
    device: th.device
    representation: DiffRepRepresentation
    diffusion_target: DiffusionTarget
    diffusion_target_keys: list[str] | None
    make_features_extractor: Callable[[], BaseFeaturesExtractor]

    def _set_representation_options(
        self,
        psi_dim: int | None,
        psi_net_arch: list[int] | None,
        score_net_arch: list[int] | None,
        rff_dim: int | None,
        rff_kind: str,
        layer_norm: bool,
        representation_activation_fn: type[nn.Module],
        score_model: str,
        noise_embedding: str,
        noise_embedding_dim: int,
        reward_head: bool,
        stacked_frames: int,
        representation_lr: float | Schedule,
        psi_input_embedding: int | None,
        reward_net_arch: list[int],
    ) -> None:
        """Check and set the representation options (see ``DiffRepSACPolicy`` for their meaning)."""
        self.psi_dim = psi_dim = check_positive_int("policy_kwargs['psi_dim']", 256 if psi_dim is None else psi_dim)
        self.psi_net_arch = check_arch("policy_kwargs['psi_net_arch']", [256] if psi_net_arch is None else psi_net_arch)
        self.score_net_arch = check_arch(
            "policy_kwargs['score_net_arch']", [512] if score_net_arch is None else score_net_arch
        )
        self.rff_dim = check_positive_int("policy_kwargs['rff_dim']", psi_dim if rff_dim is None else rff_dim)
        self.rff_kind, self.layer_norm = rff_kind, bool(layer_norm)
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
