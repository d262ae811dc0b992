"""Policy of DiffRepSAC: SAC's actor, the Diff-SR representation (ψ, ζ/ν, reward head) and the RFF critic."""

from __future__ import annotations

import warnings
from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BaseModel
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.torch_layers import (
    BaseFeaturesExtractor,
    CombinedExtractor,
    FlattenExtractor,
    NatureCNN,
    create_mlp,
)
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from stable_baselines3.common.utils import FloatSchedule
from stable_baselines3.sac.policies import Actor, SACPolicy
from torch import nn

from sb3_diffrep.common.diffusion_targets import DictStateTarget, DiffusionTarget, LatentTarget, make_diffusion_target
from sb3_diffrep.common.rff import RFFHead
from sb3_diffrep.common.score_heads import ScoreHead, make_score_head
from sb3_diffrep.common.torch_layers import TanhRescale, orthogonal_init
from sb3_diffrep.diffrep_sac.settings import PSI_TARGET_MODES, check_bool, check_choice

__all__ = [
    "PSI_TARGET_MODES",
    "REPRESENTATION_OPTIONS",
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


def check_action_space(action_space: spaces.Space, algorithm: str = "DiffRepSAC") -> spaces.Box:
    """:return: ``action_space`` if it is a ``Box``; raise a ``ValueError`` that names it (and ``algorithm``) otherwise"""
    if not isinstance(action_space, spaces.Box):
        raise ValueError(f"{algorithm} supports Box (continuous) action spaces only, got {action_space}")
    return action_space


def check_positive_int(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
        raise ValueError(f"{name} must be an int > 0, got {value!r}")
    return value


def check_arch(name: str, value: Any, allow_empty: bool = True) -> list[int]:
    if not isinstance(value, list | tuple) or not all(isinstance(w, int) and not isinstance(w, bool) and w > 0 for w in value):
        raise ValueError(f"{name} must be a list of positive ints (layer widths), got {value!r}")
    if not allow_empty and len(value) == 0:
        raise ValueError(f"{name} must have at least one layer, got {value!r}")
    return list(value)


def _critic_arch(critic_net_arch: list[int] | None, net_arch: list[int] | dict[str, list[int]] | None) -> list[int]:
    """
    Hidden widths of each Q head after the RFF layer: ``critic_net_arch`` if given, else SAC's reading of
    ``net_arch`` (a list: actor and critic; a dict: its ``qf`` entry), else ``[256]``.
    """
    if critic_net_arch is None and isinstance(net_arch, dict) and "qf" in net_arch:
        critic_net_arch = list(net_arch["qf"])
    elif critic_net_arch is None and isinstance(net_arch, list | tuple):
        critic_net_arch = list(net_arch)
    return check_arch("policy_kwargs['critic_net_arch']", [256] if critic_net_arch is None else critic_net_arch, False)


def _check_psi_routing(psi_target_mode: Any, critic_trains_psi: Any) -> tuple[str, bool]:
    """:return: ``(psi_target_mode, critic_trains_psi)``, checked alone and together"""
    mode = check_choice("psi_target_mode", psi_target_mode, PSI_TARGET_MODES)
    if check_bool("critic_trains_psi", critic_trains_psi) and mode == "ema":
        raise ValueError(
            "critic_trains_psi=True cannot be combined with psi_target_mode='ema' (the critic then reads the Polyak "
            "copy ψ̄, which no loss trains); use 'online' or 'ema_next'"
        )
    return mode, bool(critic_trains_psi)


def _resolve_psi_dim(psi_dim: int | None, feature_dim: int | None) -> int:
    """``psi_dim``, or its deprecated name ``feature_dim``, or 256."""
    if feature_dim is not None:
        if psi_dim is not None:
            raise ValueError("policy_kwargs: give psi_dim only (feature_dim is its deprecated name), not both")
        warnings.warn("policy_kwargs['feature_dim'] is deprecated: use 'psi_dim'", DeprecationWarning, stacklevel=3)
        psi_dim = feature_dim
    return check_positive_int("policy_kwargs['psi_dim']", 256 if psi_dim is None else psi_dim)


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


class DiffRepCritic(BaseModel):
    """
    Critic with ``n_critics`` RFF heads on one shared ψ: ``Q_k(s,a) = w_kᵀ ELU(W_k · RFF_k(ψ(s,a))) + b_k``.

    ψ is *not* a submodule of the critic: it belongs to the policy's representation (or is its Polyak copy), so
    that ``critic.parameters()`` (and so ``critic.optimizer`` and the Polyak update to ``critic_target``) cover the
    heads only.

    :param observation_space: Observation space
    :param action_space: Action space
    :param psi: The ψ network the heads read (held by reference)
    :param n_critics: Number of Q heads
    :param rff_dim: Number of RFF frequencies per head
    :param net_arch: Hidden widths after the RFF layer
    :param rff_kind: ``"sin"`` or ``"sincos"``
    :param layer_norm: Whether the heads use LayerNorm
    """

    psi: PsiNetwork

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
        super().__init__(observation_space, action_space, features_extractor=None)
        object.__setattr__(self, "psi", psi)  # a reference, deliberately not registered as a submodule
        self.q_networks = nn.ModuleList(
            [RFFHead(psi.psi_dim, rff_dim, net_arch, kind=rff_kind, layer_norm=layer_norm) for _ in range(n_critics)]
        )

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
            raise ValueError("DiffRepCritic.features_extractor is ψ's features extractor and cannot be replaced")

    def __setattr__(self, name: str, value: Any) -> None:
        if name == "features_extractor":  # the property, not nn.Module's submodule registration
            object.__setattr__(self, name, value)
        else:
            super().__setattr__(name, value)

    @property
    def heads(self) -> list[RFFHead]:
        """Deprecated name of ``q_networks``."""
        warnings.warn("DiffRepCritic.heads is deprecated: use q_networks", DeprecationWarning, stacklevel=2)
        return list(self.q_networks)  # type: ignore[arg-type]

    def q_values(self, psi_features: th.Tensor) -> tuple[th.Tensor, ...]:
        """
        :param psi_features: ψ(s, a), shape ``(B, d)``
        :return: ``n_critics`` tensors of shape ``(B, 1)``
        """
        return tuple(q_net(psi_features) for q_net in self.q_networks)

    def forward(self, obs: PyTorchObs, actions: th.Tensor) -> tuple[th.Tensor, ...]:
        return self.q_values(self.psi(obs, actions))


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
            self.latent_pi = nn.Sequential(
                *create_mlp(self.features_dim, -1, self.net_arch, self.activation_fn, post_linear_modules=[nn.LayerNorm])
            )
        if self.log_std_bounds is not None:
            if self.use_sde:
                raise ValueError("policy_kwargs['actor_log_std_bounds'] cannot be combined with use_sde=True")
            # SB3's clamp to [−20, 2] afterwards leaves values in [−5, 2] unchanged.
            self.log_std = nn.Sequential(self.log_std, TanhRescale(*self.log_std_bounds))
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


#: Representation options of the policy constructors, set by :meth:`RepresentationPolicyMixin._set_representation_options`.
REPRESENTATION_OPTIONS = (
    "psi_dim",
    "feature_dim",
    "psi_net_arch",
    "score_net_arch",
    "rff_dim",
    "rff_kind",
    "layer_norm",
    "representation_activation_fn",
    "score_model",
    "noise_embedding",
    "noise_embedding_dim",
    "reward_head",
    "stacked_frames",
    "representation_lr",
    "psi_input_embedding",
)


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
    diffusion_target: DiffusionTarget
    diffusion_target_keys: list[str] | None

    def _set_representation_options(
        self,
        psi_dim: int | None,
        feature_dim: int | None,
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
        self.psi_dim = psi_dim = _resolve_psi_dim(psi_dim, feature_dim)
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


#: Arguments that DiffRepSACPolicy passes on to SACPolicy unchanged (``optimizer_kwargs`` gets a default first).
_SAC_POLICY_ARGUMENTS = (
    "net_arch",
    "activation_fn",
    "use_sde",
    "log_std_init",
    "use_expln",
    "clip_mean",
    "features_extractor_class",
    "features_extractor_kwargs",
    "normalize_images",
    "optimizer_class",
    "n_critics",
    "share_features_extractor",
)


class DiffRepSACPolicy(RepresentationPolicyMixin, SACPolicy):
    """
    Policy class for DiffRepSAC: SB3's SAC actor, the Diff-SR representation and the RFF critic.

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
    :param critic_net_arch: Hidden widths of each Q head after the RFF layer (at least one: φ = ELU(W · RFF(ψ)));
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
    :param feature_dim: Deprecated name of ``psi_dim``
    """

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
        psi_dim: int | None = None,
        psi_net_arch: list[int] | None = None,
        score_net_arch: list[int] | None = None,
        critic_net_arch: list[int] | None = None,
        rff_dim: int | None = None,
        rff_kind: str = "sin",
        layer_norm: bool = False,
        representation_activation_fn: type[nn.Module] = nn.ELU,
        score_model: str = "energy",
        noise_embedding: str = "alpha_bar",
        noise_embedding_dim: int = 32,
        reward_head: bool = False,
        psi_target_mode: str = "online",
        critic_trains_psi: bool = False,
        diffusion_target_keys: list[str] | None = None,
        stacked_frames: int = 1,
        representation_lr: float | Schedule = 3e-4,
        psi_input_embedding: int | None = None,
        actor_log_std_bounds: tuple[float, float] | None = None,
        actor_layer_norm: bool = False,
        actor_ortho_init: bool = False,
        feature_dim: int | None = None,
    ):
        arguments = locals()
        check_action_space(action_space)
        check_bool("policy_kwargs['share_features_extractor']", share_features_extractor)
        self.critic_net_arch = _critic_arch(critic_net_arch, net_arch)
        self.n_critics = check_positive_int("policy_kwargs['n_critics']", n_critics)
        self._set_representation_options(
            **{name: arguments[name] for name in REPRESENTATION_OPTIONS}, reward_net_arch=self.critic_net_arch
        )
        self.psi_target_mode, self.critic_trains_psi = _check_psi_routing(psi_target_mode, critic_trains_psi)
        self.diffusion_target_keys = None if diffusion_target_keys is None else list(diffusion_target_keys)
        self.actor_options = dict(
            log_std_bounds=actor_log_std_bounds, layer_norm=actor_layer_norm, ortho_init=actor_ortho_init
        )
        if optimizer_kwargs is None and optimizer_class in (th.optim.Adam, th.optim.AdamW):
            optimizer_kwargs = dict(fused=True)  # one kernel per step, not a loop over the parameters (perf-notes)
        sac_arguments = {name: arguments[name] for name in _SAC_POLICY_ARGUMENTS}
        super().__init__(observation_space, action_space, lr_schedule, **sac_arguments, optimizer_kwargs=optimizer_kwargs)

    @property
    def feature_dim(self) -> int:
        """Deprecated name of ``psi_dim``."""
        warnings.warn("DiffRepSACPolicy.feature_dim is deprecated: use psi_dim", DeprecationWarning, stacklevel=2)
        return self.psi_dim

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
        # The critic optimizer steps the Q heads only; with critic_trains_psi, the critic loss's gradient on ψ is
        # applied by ψ's one optimizer, representation.optimizer (see DiffRepSAC._critic_step).
        self.critic.optimizer = self.optimizer_class(
            [{"params": list(self.critic.parameters())}], lr=lr_schedule(1), **self.optimizer_kwargs  # type: ignore[call-arg]
        )

    def make_actor(self, features_extractor: BaseFeaturesExtractor | None = None) -> DiffRepActor:
        actor_kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)
        detach_features = features_extractor is not None  # a shared extractor: ψ's
        return DiffRepActor(**actor_kwargs, **self.actor_options, detach_features=detach_features).to(self.device)

    def make_critic(  # type: ignore[override]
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

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            share_features_extractor=self.share_features_extractor,
            normalize_images=self.normalize_images,
            **self._representation_constructor_parameters(),
            critic_net_arch=self.critic_net_arch,
            psi_target_mode=self.psi_target_mode,
            critic_trains_psi=self.critic_trains_psi,
            diffusion_target_keys=self.diffusion_target_keys,
            actor_log_std_bounds=self.actor_options["log_std_bounds"],
            actor_layer_norm=self.actor_options["layer_norm"],
            actor_ortho_init=self.actor_options["ortho_init"],
        )
        return data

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
        if all(module.training == mode for module in (self, self.actor, self.critic, self.representation)):
            return
        super().set_training_mode(mode)
        self.representation.train(mode)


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
            observation_space, action_space, lr_schedule, *args, features_extractor_class=features_extractor_class, **kwargs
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
            observation_space, action_space, lr_schedule, *args, features_extractor_class=features_extractor_class, **kwargs
        )


MlpPolicy = DiffRepSACPolicy
CnnPolicy = DiffRepCnnPolicy
MultiInputPolicy = DiffRepMultiInputPolicy
