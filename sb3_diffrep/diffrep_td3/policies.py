"""Policy of DiffRepTD3: TD3's deterministic actor and its target, the Diff-SR representation and the RFF critic."""

from __future__ import annotations

from typing import Any, ClassVar

from gymnasium import spaces
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, CombinedExtractor, FlattenExtractor, NatureCNN
from stable_baselines3.common.type_aliases import Schedule
from stable_baselines3.td3.policies import Actor, TD3Policy

from sb3_diffrep.common.policies import TargetCriticPolicyMixin
from sb3_diffrep.common.torch_layers import layer_norm_mlp
from sb3_diffrep.common.validation import check_bool


class DiffRepTD3Policy(TargetCriticPolicyMixin, TD3Policy):  # type: ignore[misc]
    """
    Policy class for DiffRepTD3: SB3's TD3 actor and its target, the Diff-SR representation (ψ, the score head, the
    reward head) and twin RFF Q heads on ψ with their target (ψ̄ for ``psi_target_mode`` ``"ema_next"`` / ``"ema"``).
    The keyword arguments are SB3's ``TD3Policy``'s and ``DiffRepSACPolicy``'s critic and representation options, with
    the same meaning (taken by :class:`~sb3_diffrep.common.policies.TargetCriticPolicyMixin`); ``features_extractor_class``
    ``None`` is the policy's default; ``actor_layer_norm`` adds LayerNorm after each hidden layer of the actor (the 2025
    code's). ``share_features_extractor`` must be False: ψ and the actor each have their own extractor.
    """

    algorithm_name = "DiffRepTD3"
    default_features_extractor: ClassVar[type[BaseFeaturesExtractor]] = FlattenExtractor

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        features_extractor_class: type[BaseFeaturesExtractor] | None = None,
        share_features_extractor: bool = False,
        actor_layer_norm: bool = False,
        **kwargs: Any,
    ) -> None:
        if check_bool("policy_kwargs['share_features_extractor']", share_features_extractor):
            raise ValueError("policy_kwargs['share_features_extractor']=True is not supported by DiffRepTD3")
        self.actor_layer_norm = check_bool("policy_kwargs['actor_layer_norm']", actor_layer_norm)
        extractor = features_extractor_class or self.default_features_extractor
        super().__init__(observation_space, action_space, lr_schedule, features_extractor_class=extractor, **kwargs)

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
            mu = layer_norm_mlp(actor.features_dim, action_dim, actor.net_arch, actor.activation_fn, squash_output=True)
            actor.mu = mu.to(self.device)
        return actor

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {**super()._get_constructor_parameters(), "actor_layer_norm": self.actor_layer_norm}


class DiffRepTD3CnnPolicy(DiffRepTD3Policy):
    """DiffRepTD3 policy for images: ψ and the actor each get a ``NatureCNN``; the latent target as ``DiffRepSAC``'s."""

    default_features_extractor = NatureCNN


class DiffRepTD3MultiInputPolicy(DiffRepTD3Policy):
    """DiffRepTD3 policy for ``Dict`` observations (``CombinedExtractor``); the target keys as ``DiffRepSAC``'s."""

    default_features_extractor = CombinedExtractor


MlpPolicy = DiffRepTD3Policy
CnnPolicy = DiffRepTD3CnnPolicy
MultiInputPolicy = DiffRepTD3MultiInputPolicy
