"""Policy of DiffRepTD3: TD3's deterministic actor and its target, the Diff-SR representation and the RFF critic."""

from __future__ import annotations

from typing import Any, ClassVar

import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.torch_layers import (
    BaseFeaturesExtractor,
    CombinedExtractor,
    FlattenExtractor,
    NatureCNN,
    create_mlp,
)
from stable_baselines3.common.type_aliases import Schedule
from stable_baselines3.td3.policies import Actor, TD3Policy
from torch import nn
from typing_extensions import Unpack

from sb3_diffrep.common.policies import RepresentationOptions, TargetCriticPolicyMixin, default_optimizer_kwargs
from sb3_diffrep.common.validation import check_action_space, check_bool


class DiffRepTD3Policy(TargetCriticPolicyMixin, TD3Policy):  # type: ignore[misc]
    """
    Policy class for DiffRepTD3: SB3's TD3 actor and its target, the Diff-SR representation (ψ, the score head, the
    reward head) and twin RFF Q heads on ψ with their target (ψ̄ for ``psi_target_mode`` ``"ema_next"`` / ``"ema"``).
    The parameters are SB3's ``TD3Policy``'s and ``DiffRepSACPolicy``'s critic options (``critic_net_arch``,
    ``psi_target_mode``, ``critic_trains_psi``, ``diffusion_target_keys``) and representation options
    (``**representation_options``: :class:`~sb3_diffrep.common.policies.RepresentationOptions`), with the same
    meaning; ``features_extractor_class`` ``None`` is the policy's default; ``actor_layer_norm`` adds LayerNorm after
    each hidden layer of the actor (the 2025 code's actor). ``share_features_extractor`` must be False: ψ (trained by
    score matching) and the actor each have their own extractor.
    """

    default_features_extractor: ClassVar[type[BaseFeaturesExtractor]] = FlattenExtractor

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        features_extractor_class: type[BaseFeaturesExtractor] | None = None,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        n_critics: int = 2,
        share_features_extractor: bool = False,
        critic_net_arch: list[int] | None = None,
        psi_target_mode: str = "online",
        critic_trains_psi: bool = False,
        diffusion_target_keys: list[str] | None = None,
        actor_layer_norm: bool = False,
        **representation_options: Unpack[RepresentationOptions],
    ) -> None:
        check_action_space(action_space, "DiffRepTD3")
        if check_bool("policy_kwargs['share_features_extractor']", share_features_extractor):
            raise ValueError("policy_kwargs['share_features_extractor']=True is not supported by DiffRepTD3")
        self._set_critic_options(
            net_arch, critic_net_arch, n_critics, psi_target_mode, critic_trains_psi, diffusion_target_keys
        )
        self._set_representation_options(reward_net_arch=self.critic_net_arch, **representation_options)
        self.actor_layer_norm = check_bool("policy_kwargs['actor_layer_norm']", actor_layer_norm)
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=net_arch,
            activation_fn=activation_fn,
            features_extractor_class=features_extractor_class or self.default_features_extractor,
            features_extractor_kwargs=features_extractor_kwargs,
            normalize_images=normalize_images,
            optimizer_class=optimizer_class,
            optimizer_kwargs=default_optimizer_kwargs(optimizer_class, optimizer_kwargs),
            n_critics=n_critics,
        )

    def _build(self, lr_schedule: Schedule) -> None:
        """TD3's actor and its target, then ψ and the score head, then the critics (``_build_critics``)."""
        self.actor, self.actor_target = self.make_actor(), self.make_actor()
        self.actor_target.load_state_dict(self.actor.state_dict())
        self.actor_target.set_training_mode(False)
        self.actor.optimizer = self.optimizer_class(self.actor.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)  # type: ignore[call-arg]
        self.representation = self.make_representation()
        self._build_critics(lr_schedule)

    def make_actor(self, features_extractor: BaseFeaturesExtractor | None = None) -> Actor:
        actor = super().make_actor(features_extractor)
        if self.actor_layer_norm:  # μ rebuilt with LayerNorm after each hidden linear layer
            action_dim = get_action_dim(self.action_space)
            layers = create_mlp(
                actor.features_dim, action_dim, actor.net_arch, actor.activation_fn, True, post_linear_modules=[nn.LayerNorm]
            )
            actor.mu = nn.Sequential(*layers).to(self.device)
        return actor

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {
            **super()._get_constructor_parameters(),
            "normalize_images": self.normalize_images,
            "actor_layer_norm": self.actor_layer_norm,
            **self._critic_constructor_parameters(),
        }


class DiffRepTD3CnnPolicy(DiffRepTD3Policy):
    """DiffRepTD3 policy for images: ψ and the actor each get a ``NatureCNN``; the latent target as ``DiffRepSAC``'s."""

    default_features_extractor = NatureCNN


class DiffRepTD3MultiInputPolicy(DiffRepTD3Policy):
    """DiffRepTD3 policy for ``Dict`` observations (``CombinedExtractor``); the target keys as ``DiffRepSAC``'s."""

    default_features_extractor = CombinedExtractor


MlpPolicy = DiffRepTD3Policy
CnnPolicy = DiffRepTD3CnnPolicy
MultiInputPolicy = DiffRepTD3MultiInputPolicy
