"""Policy of DiffRepSAC: SAC's actor, the Diff-SR representation (ψ, ζ/ν, reward head) and the RFF critic."""

from __future__ import annotations

from typing import Any, cast

import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import (
    BaseFeaturesExtractor,
    CombinedExtractor,
    FlattenExtractor,
    NatureCNN,
)
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from stable_baselines3.sac.policies import Actor, SACPolicy
from torch import nn
from typing_extensions import Unpack

from sb3_diffrep.common.diffusion_targets import DiffusionTarget
from sb3_diffrep.common.policies import (
    DiffRepCritic,
    DiffRepRepresentation,
    PsiNetwork,
    RepresentationOptions,
    RepresentationPolicyMixin,
    TargetCriticPolicyMixin,
)
from sb3_diffrep.common.settings import PSI_TARGET_MODES
from sb3_diffrep.common.torch_layers import TanhRescale, layer_norm_mlp, orthogonal_init
from sb3_diffrep.common.validation import check_action_space, check_arch, check_bool, check_positive_int

__all__ = [
    "PSI_TARGET_MODES",
    "CnnPolicy",
    "DiffRepActor",
    "DiffRepCnnPolicy",
    "DiffRepCritic",
    "DiffRepMultiInputPolicy",
    "DiffRepRepresentation",
    "DiffRepSACPolicy",
    "MlpPolicy",
    "MultiInputPolicy",
    "PsiNetwork",
    "RepresentationPolicyMixin",
    "check_action_space",
    "check_arch",
    "check_positive_int",
]


class DiffRepActor(Actor):
    """
    SB3's SAC actor with three options of the reference codes (all off by default: SB3's actor).

    :param log_std_bounds: ``(low, high)``: log σ squashed into the bounds by a tanh rescale (2024 code: ``(−5, 2)``)
        instead of SB3's clamp to ``[−20, 2]``. Not with gSDE
    :param layer_norm: LayerNorm after each hidden linear layer (2025 code)
    :param ortho_init: Orthogonal weights and zero biases for every linear layer (2024 code)
    :param detach_features: Whether the features extractor runs without gradient, so that the actor loss does not
        train it (``share_features_extractor=True``: the extractor is ψ's, trained by the representation loss)
    :param kwargs: Arguments of SB3's ``Actor``
    """

    def __init__(
        self,
        *args: Any,
        log_std_bounds: tuple[float, float] | None = None,
        layer_norm: bool = False,
        ortho_init: bool = False,
        detach_features: bool = False,
        **kwargs: Any,
    ) -> None:
        super().__init__(*args, **kwargs)
        self.detach_features = detach_features
        self.log_std_bounds = None if log_std_bounds is None else (float(log_std_bounds[0]), float(log_std_bounds[1]))
        self.layer_norm = layer_norm
        self.ortho_init = ortho_init
        if layer_norm:
            self.latent_pi = layer_norm_mlp(self.features_dim, -1, self.net_arch, self.activation_fn)
        if self.log_std_bounds is not None:
            if self.use_sde:
                raise ValueError("policy_kwargs['actor_log_std_bounds'] cannot be combined with use_sde=True")
            # SB3's clamp to [−20, 2] afterwards leaves values in [−5, 2] unchanged.
            self.log_std = nn.Sequential(cast(nn.Module, self.log_std), TanhRescale(*self.log_std_bounds))  # type: ignore[assignment]
        if ortho_init:
            self.apply(orthogonal_init)

    def extract_features(self, obs: PyTorchObs, features_extractor: BaseFeaturesExtractor) -> th.Tensor:  # type: ignore[override]
        if not self.detach_features:
            return super().extract_features(obs, features_extractor)
        with th.no_grad():  # as SB3's critic reads an extractor shared with the actor
            return super().extract_features(obs, features_extractor)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            log_std_bounds=self.log_std_bounds,
            layer_norm=self.layer_norm,
            ortho_init=self.ortho_init,
            detach_features=self.detach_features,
        )
        return data


class DiffRepSACPolicy(TargetCriticPolicyMixin, SACPolicy):  # type: ignore[misc]
    """
    Policy class for DiffRepSAC: SB3's SAC actor, the Diff-SR representation and the RFF critic. The representation
    options (``psi_dim`` to ``psi_input_embedding`` below) are keyword arguments declared once, by
    :class:`~sb3_diffrep.common.policies.RepresentationOptions` (``**representation_options``).

    :param observation_space: Observation space
    :param action_space: Action space (a ``Box``)
    :param lr_schedule: Learning rate schedule of actor and critic
    :param net_arch: Hidden widths as in SAC: a list sets the actor and the Q heads (after their RFF layer), a dict
        ``dict(pi=[...], qf=[...])`` sets them apart; ``critic_net_arch`` overrides the Q heads' widths
    :param activation_fn: Activation function of the actor
    :param use_sde: Whether to use State Dependent Exploration
    :param log_std_init: Initial value for the log standard deviation
    :param use_expln: Use ``expln()`` instead of ``exp()`` for gSDE
    :param clip_mean: Clip the mean output when using gSDE
    :param features_extractor_class: Observation features extractor (the actor and ψ each get their own, unless
        ``share_features_extractor``)
    :param features_extractor_kwargs: Keyword arguments of the features extractor
    :param normalize_images: Whether to divide image observations by 255
    :param optimizer_class: Optimizer of actor, critic and representation
    :param optimizer_kwargs: Keyword arguments of the optimizers (excluding the learning rate); ``None`` means
        ``dict(fused=True)`` for Adam and AdamW (torch's fused implementation, on CPU and GPU)
    :param n_critics: Number of Q heads sharing ψ
    :param share_features_extractor: Whether the actor reads ψ's features extractor instead of its own (one image
        encoder instead of two). The actor reads it without gradient, so the extractor is trained by the
        representation loss only (and by the critic loss with ``critic_trains_psi``), never by the actor loss; the
        actor's optimizer does not hold it. SB3's SAC shares the actor's extractor, trained by the actor loss, instead
    :param psi_dim: Dimension ``d`` of ψ(s, a) (``None``: 256)
    :param psi_net_arch: Hidden widths of ψ
    :param score_net_arch: Hidden widths of ζ (bilinear head) or ν (energy head)
    :param critic_net_arch: Hidden widths of each Q head after the RFF layer (φ = ELU(W · RFF(ψ)); none: Q linear on RFF(ψ));
        ``None``: from ``net_arch`` as in SAC, else ``[256]``
    :param rff_dim: Number of RFF frequencies of each Q head (and of the reward head); ``None``: ``psi_dim``
    :param rff_kind: ``"sin"`` (2024 code) or ``"sincos"`` (2025 code)
    :param layer_norm: LayerNorm in ψ, the score head and on the critic input and hidden layers (2025 code)
    :param representation_activation_fn: Activation of ψ and the score head
    :param score_model: ``"energy"`` (ν ∈ R^d, ζ = ∇ν by autograd: the paper's EBM, the library default) or
        ``"bilinear"`` (ζ ∈ R^{d×|S|} as a network output, as in both reference codes)
    :param noise_embedding: How the noise level enters ζ: ``"alpha_bar"`` (raw ᾱ) or ``"sinusoidal"``
    :param noise_embedding_dim: Dimension of the sinusoidal noise embedding
    :param reward_head: Whether to build the reward-prediction head on ψ (set by ``DiffRepSAC`` from ``reward_coef``)
    :param psi_target_mode: Which ψ the critic heads read (set by ``DiffRepSAC``): ``"online"`` (ψ everywhere),
        ``"ema_next"`` (a Polyak copy ψ̄ for the next-state features of the Bellman target), ``"ema"``
        (ψ̄ for all critic and actor features)
    :param critic_trains_psi: Whether the critic loss also trains ψ, its encoder included (set by ``DiffRepSAC``);
        ψ keeps one optimizer, ``representation.optimizer``
    :param diffusion_target_keys: ``Dict`` observations: the keys whose next values are diffused (``None``:
        ``["observation"]`` for goal-conditioned spaces, every key otherwise); see
        :mod:`sb3_diffrep.common.diffusion_targets`
    :param stacked_frames: Vector observations stacked ``L`` times along the last axis (``VecFrameStack``, zoo
        ``frame_stack``): only the newest frame of the next observation is diffused
    :param representation_lr: Initial learning rate of the representation optimizer (float or schedule; set by
        ``DiffRepSAC``, which also follows its schedule)
    :param psi_input_embedding: Width of separate s and a embedding towers before ψ's MLP (2025 code: 128)
    :param actor_log_std_bounds: ``(low, high)`` tanh-rescale bounds of the actor's log σ (2024 code: ``(−5, 2)``);
        ``None``: SB3's clamp
    :param actor_layer_norm: LayerNorm in the actor's hidden layers (2025 code)
    :param actor_ortho_init: Orthogonal initialisation of the actor (2024 code)
    """

    algorithm_name = "DiffRepSAC"
    actor: DiffRepActor
    critic: DiffRepCritic  # type: ignore[assignment]
    critic_target: DiffRepCritic  # type: ignore[assignment]
    representation: DiffRepRepresentation
    psi_target: PsiNetwork | None
    diffusion_target: DiffusionTarget

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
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
        critic_net_arch: list[int] | None = None,
        psi_target_mode: str = "online",
        critic_trains_psi: bool = False,
        diffusion_target_keys: list[str] | None = None,
        actor_log_std_bounds: tuple[float, float] | None = None,
        actor_layer_norm: bool = False,
        actor_ortho_init: bool = False,
        **representation_options: Unpack[RepresentationOptions],
    ):
        check_bool("policy_kwargs['share_features_extractor']", share_features_extractor)
        self.actor_log_std_bounds = actor_log_std_bounds
        self.actor_layer_norm = check_bool("policy_kwargs['actor_layer_norm']", actor_layer_norm)
        self.actor_ortho_init = check_bool("policy_kwargs['actor_ortho_init']", actor_ortho_init)
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=net_arch,
            activation_fn=activation_fn,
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
            critic_net_arch=critic_net_arch,
            psi_target_mode=psi_target_mode,
            critic_trains_psi=critic_trains_psi,
            diffusion_target_keys=diffusion_target_keys,
            **representation_options,
        )

    def _build(self, lr_schedule: Schedule) -> None:
        if self.share_features_extractor:
            # ψ first: the actor reads ψ's extractor (detached); the representation optimizer trains it.
            self.representation = self.make_representation()
            self.actor = self.make_actor(self.representation.psi.features_extractor)
            actor_parameters = [param for name, param in self.actor.named_parameters() if "features_extractor" not in name]
        else:
            self.actor = self.make_actor()
            actor_parameters = list(self.actor.parameters())
        self.actor.optimizer = self.optimizer_class(actor_parameters, lr=lr_schedule(1), **self.optimizer_kwargs)  # type: ignore[call-arg]

        if not self.share_features_extractor:
            self.representation = self.make_representation()
        self._build_critics(lr_schedule)

    def make_actor(self, features_extractor: BaseFeaturesExtractor | None = None) -> DiffRepActor:
        actor_kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)
        detach_features = features_extractor is not None  # a shared extractor: ψ's
        return DiffRepActor(
            **actor_kwargs,
            log_std_bounds=self.actor_log_std_bounds,
            layer_norm=self.actor_layer_norm,
            ortho_init=self.actor_ortho_init,
            detach_features=detach_features,
        ).to(self.device)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            share_features_extractor=self.share_features_extractor,
            actor_log_std_bounds=self.actor_log_std_bounds,
            actor_layer_norm=self.actor_layer_norm,
            actor_ortho_init=self.actor_ortho_init,
        )
        return data


class DiffRepCnnPolicy(DiffRepSACPolicy):
    """
    DiffRepSAC policy for image observations (uint8 ``HxWxC`` or ``CxHxW``): the actor and ψ each get an image
    encoder (SB3's ``NatureCNN`` by default; with ``share_features_extractor=True`` the actor reads ψ's, detached);
    ψ reads its encoder's features and the action, and the score model diffuses the next observation's latent from a
    Polyak copy of ψ's encoder. The encoder is trained by the representation loss (and by the critic with
    ``critic_trains_psi=True``, as in the authors' image code).
    See :class:`DiffRepSACPolicy` for the parameters.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        *args: Any,
        features_extractor_class: type[BaseFeaturesExtractor] = NatureCNN,
        **kwargs: Any,
    ) -> None:
        super().__init__(
            observation_space, action_space, lr_schedule, *args, features_extractor_class=features_extractor_class, **kwargs  # type: ignore[misc]
        )


class DiffRepMultiInputPolicy(DiffRepSACPolicy):
    """
    DiffRepSAC policy for ``Dict`` observations (SB3's ``CombinedExtractor`` by default): ψ reads every key, the
    score model diffuses the keys in ``diffusion_target_keys`` (for goal-conditioned envs, the next ``observation``
    only, so that HER's relabelled goals leave the target valid): vector keys as they are, discrete keys as their
    one-hot / 0/1 vectors, image keys as the standardised latent of a Polyak copy of ψ's CNN for that key (as
    ``CnnPolicy``). See :class:`DiffRepSACPolicy` for the parameters.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        *args: Any,
        features_extractor_class: type[BaseFeaturesExtractor] = CombinedExtractor,
        **kwargs: Any,
    ) -> None:
        super().__init__(
            observation_space, action_space, lr_schedule, *args, features_extractor_class=features_extractor_class, **kwargs  # type: ignore[misc]
        )


MlpPolicy = DiffRepSACPolicy
CnnPolicy = DiffRepCnnPolicy
MultiInputPolicy = DiffRepMultiInputPolicy
