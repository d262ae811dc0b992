"""
What the score model diffuses: the vector ``s′`` whose conditional law ``P(s′|s,a)`` ψ(s,a) has to explain.

* :class:`StateTarget` (vector ``Box``, ``Discrete``, ``MultiDiscrete`` or ``MultiBinary`` observations): the
  preprocessed next observation, flattened. With ``stacked_frames = L`` (observations stacked by ``VecFrameStack``,
  newest frame last) only the newest frame of ``s′`` is diffused: the older ``L − 1`` frames are copies of frames
  already in ``s`` and carry no information about the transition.
* :class:`DictStateTarget` (``Dict`` observations): the concatenation of some keys of the next observation, each
  entry as :class:`StateTarget` or (image entries) :class:`LatentTarget` would diffuse it. For goal-conditioned
  envs (``observation``, ``achieved_goal``, ``desired_goal``) the default is ``observation`` only: the transition
  law does not depend on the goal, so relabelling goals (HER) leaves the target valid.
* :class:`LatentTarget` (image observations): the next observation's latent from a Polyak-averaged copy of ψ's
  image encoder (the authors' image design diffuses an encoder latent of the next frame), standardised per sample
  so that its scale cannot shrink towards zero.

**Discrete entries.** ``Discrete`` and ``MultiDiscrete`` observations are diffused as the one-hot vectors (one
block per component) and ``MultiBinary`` as the 0/1 vectors that SB3's ``preprocess_obs`` gives the actor, ψ and
SAC's networks: the score model works on the continuous relaxation of that vector in ``[0, 1]^k``. The noise
schedule treats these coordinates as any others: ``s̃′ = √ᾱ s′ + σ√(1 − ᾱ) ε`` moves the corner of the cube
towards the origin and blurs it with Gaussian noise, nothing projects ``s̃′`` back onto the one-hot vectors or
``{0, 1}^k``, and none is needed, since the diffusion model is never sampled. The denoising loss regresses the
noise, which stays well defined when ``P(s′|s, a)`` is a set of point masses; at the low noise levels of the
default schedule (σ = 0.449 against a distance of √2 between two one-hot vectors) the noisy target still tells the
categories apart, so ψ(s, a) has to encode which next state is likely, while high noise levels wash the
category out as they wash out any state.
"""

from __future__ import annotations

import copy
from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import is_image_space, preprocess_obs
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import PyTorchObs
from torch import nn
from torch.nn import functional as F

#: Key names of gymnasium-robotics / SB3 goal-conditioned observations.
GOAL_KEYS = ("observation", "achieved_goal", "desired_goal")


#: Spaces diffused as their preprocessed vector: one-hot (``Discrete``, ``MultiDiscrete``) or 0/1 (``MultiBinary``).
DISCRETE_SPACES = (spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary)

#: What the error messages list as supported.
SUPPORTED = (
    "vector Box, Discrete, MultiDiscrete and MultiBinary (MlpPolicy; discrete entries are diffused as their one-hot or "
    "0/1 vector), image Box (CnnPolicy) and Dict of those (MultiInputPolicy)"
)


def is_image(space: spaces.Space) -> bool:
    """:return: Whether ``space`` is an image ``Box`` (uint8, 3 axes) as SB3 reads it"""
    return isinstance(space, spaces.Box) and is_image_space(space, check_channels=False)


def _check_vector_space(name: str, space: spaces.Space) -> spaces.Space:
    """:return: ``space`` if it is diffused as its preprocessed vector; raise a ``ValueError`` naming it otherwise"""
    if isinstance(space, DISCRETE_SPACES) or (isinstance(space, spaces.Box) and not is_image(space)):
        return space
    raise ValueError(
        f"DiffRepSAC cannot diffuse {name}: {type(space).__name__} spaces ({space}) are not supported. Supported: {SUPPORTED}"
    )


class DiffusionTarget(nn.Module):
    """
    Base class: maps a batch of next observations to the diffused vector, shape ``(B, output_dim)``.

    :param observation_space: Observation space of the env
    :param normalize_images: Whether images are divided by 255 (as in the policy)
    """

    output_dim: int

    def __init__(self, observation_space: spaces.Space, normalize_images: bool = True) -> None:
        super().__init__()
        self.observation_space = observation_space
        self.normalize_images = normalize_images

    def _preprocess(self, next_obs: PyTorchObs) -> Any:
        return preprocess_obs(next_obs, self.observation_space, normalize_images=self.normalize_images)

    def encoder_pairs(self, encoder: BaseFeaturesExtractor) -> list[tuple[nn.Module, nn.Module]]:
        """
        :param encoder: ψ's features extractor
        :return: ``(module of ψ's encoder, its Polyak copy in this target)`` for each latent the target diffuses
            (empty without image entries); the copies follow the online modules with ``encoder_tau``
        """
        return []


class StateTarget(DiffusionTarget):
    """
    The preprocessed, flattened next observation (its newest frame when observations are frame-stacked): the
    vector itself, or the one-hot / 0/1 vector of a discrete observation (see the module docstring).

    :param observation_space: A vector ``Box``, ``Discrete``, ``MultiDiscrete`` or ``MultiBinary`` space
    :param normalize_images: Unused for vector spaces
    :param stacked_frames: Number ``L`` of frames stacked along the last axis (``VecFrameStack``)
    """

    def __init__(self, observation_space: spaces.Space, normalize_images: bool = True, stacked_frames: int = 1) -> None:
        super().__init__(observation_space, normalize_images)
        space = _check_vector_space("the observation", observation_space)
        self.stacked_frames = _frame_count(stacked_frames, space, "the observation")
        self.output_dim = int(spaces.flatdim(space)) // self.stacked_frames

    def forward(self, next_obs: PyTorchObs) -> th.Tensor:
        processed = self._preprocess(next_obs)
        return _newest_frame(processed, self.stacked_frames)


class DictStateTarget(DiffusionTarget):
    """
    Concatenation, in the order of ``keys``, of the next-observation entries ``keys``: vector and discrete entries
    preprocessed and flattened (each entry's newest frame), image entries as the standardised latent of a
    Polyak-averaged copy of ψ's encoder for that key (as :class:`LatentTarget` for ``CnnPolicy``).

    :param observation_space: A ``Dict`` space
    :param normalize_images: Whether images are divided by 255 (as in the policy)
    :param keys: The keys to diffuse; ``None``: ``["observation"]`` for goal-conditioned spaces, every key otherwise
    :param stacked_frames: Number ``L`` of frames stacked along the last axis of each vector entry (image entries
        are encoded whole, as ψ reads them)
    :param encoder: ψ's features extractor, needed for image entries: its per-key extractors ``extractors[key]``
        (SB3's ``CombinedExtractor``) are copied
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        normalize_images: bool = True,
        keys: list[str] | None = None,
        stacked_frames: int = 1,
        encoder: BaseFeaturesExtractor | None = None,
    ) -> None:
        super().__init__(observation_space, normalize_images)
        assert isinstance(observation_space, spaces.Dict)
        self.keys = default_target_keys(observation_space) if keys is None else list(keys)
        if not self.keys:
            raise ValueError("policy_kwargs['diffusion_target_keys'] must name at least one key of the Dict observation")
        unknown = [key for key in self.keys if key not in observation_space.spaces]
        if unknown:
            raise ValueError(
                f"policy_kwargs['diffusion_target_keys'] names {unknown}, which are not keys of the observation space "
                f"(keys: {list(observation_space.spaces)})"
            )
        self.stacked_frames = stacked_frames
        self.image_keys = [key for key in self.keys if is_image(observation_space.spaces[key])]
        self.encoders = nn.ModuleDict({key: _frozen_copy(_key_encoder(encoder, key)) for key in self.image_keys})
        self.frames: dict[str, int] = {}
        dims = []
        for key in self.keys:
            if key in self.encoders:
                dims.append(int(self.encoders[key].features_dim))  # type: ignore[arg-type]
                continue
            space = _check_vector_space(f"the Dict key {key!r}", observation_space.spaces[key])
            self.frames[key] = _frame_count(stacked_frames, space, f"key {key!r}")
            dims.append(int(spaces.flatdim(space)) // self.frames[key])
        self.output_dim = sum(dims)

    def forward(self, next_obs: PyTorchObs) -> th.Tensor:
        assert isinstance(next_obs, dict)
        processed = self._preprocess({key: next_obs[key] for key in self.keys})
        parts = []
        for key in self.keys:
            if key in self.encoders:
                parts.append(_standardised_latent(self.encoders[key], processed[key]))
            else:
                parts.append(_newest_frame(processed[key], self.frames[key]))
        return th.cat(parts, dim=1)

    def encoder_pairs(self, encoder: BaseFeaturesExtractor) -> list[tuple[nn.Module, nn.Module]]:
        return [(_key_encoder(encoder, key), self.encoders[key]) for key in self.image_keys]

    def train(self, mode: bool = True) -> DictStateTarget:
        super().train(mode)
        self.encoders.train(False)  # the copies are never trained
        return self


class LatentTarget(DiffusionTarget):
    """
    ``LayerNorm(f̄(s′))``: the latent of the next observation from ``f̄``, a Polyak-averaged copy of ψ's encoder
    (updated by :meth:`polyak_update`), standardised per sample without learnable parameters.

    :param observation_space: An image ``Box`` space
    :param normalize_images: Whether images are divided by 255
    :param encoder: ψ's features extractor; the target holds a frozen copy of it
    """

    def __init__(self, observation_space: spaces.Space, encoder: BaseFeaturesExtractor, normalize_images: bool = True) -> None:
        super().__init__(observation_space, normalize_images)
        self.encoder = _frozen_copy(encoder)
        self.output_dim = int(encoder.features_dim)

    def forward(self, next_obs: PyTorchObs) -> th.Tensor:
        return _standardised_latent(self.encoder, self._preprocess(next_obs))

    def encoder_pairs(self, encoder: BaseFeaturesExtractor) -> list[tuple[nn.Module, nn.Module]]:
        return [(encoder, self.encoder)]

    def train(self, mode: bool = True) -> LatentTarget:
        # The copy is never trained: keep it in evaluation mode whatever the policy's mode.
        return super().train(False)


def default_target_keys(observation_space: spaces.Dict) -> list[str]:
    """
    :param observation_space: A ``Dict`` observation space
    :return: ``["observation"]`` for goal-conditioned spaces (``observation``/``achieved_goal``/``desired_goal``),
        otherwise every key
    """
    if set(GOAL_KEYS) <= set(observation_space.spaces):
        return ["observation"]
    return list(observation_space.spaces)


def make_diffusion_target(
    observation_space: spaces.Space,
    encoder: BaseFeaturesExtractor,
    normalize_images: bool = True,
    keys: list[str] | None = None,
    stacked_frames: int = 1,
) -> DiffusionTarget:
    """
    The diffusion target of an observation space: latent (images), dict entries (``Dict``) or state (vector ``Box``,
    ``Discrete``, ``MultiDiscrete``, ``MultiBinary``).

    :param observation_space: Observation space of the env
    :param encoder: ψ's features extractor (copied, or its per-key parts copied, for image targets)
    :param normalize_images: Whether images are divided by 255
    :param keys: ``Dict`` keys to diffuse (``None``: see :func:`default_target_keys`)
    :param stacked_frames: Frames stacked along the last axis of vector observations (newest last)
    :return: The target module
    """
    if keys is not None and not isinstance(observation_space, spaces.Dict):
        raise ValueError(f"policy_kwargs['diffusion_target_keys'] needs a Dict observation space, got {observation_space}")
    if isinstance(observation_space, spaces.Dict):
        return DictStateTarget(observation_space, normalize_images, keys=keys, stacked_frames=stacked_frames, encoder=encoder)
    if is_image(observation_space):
        if stacked_frames != 1:
            raise ValueError(
                "policy_kwargs['stacked_frames'] applies to vector observations; image observations diffuse the "
                "encoder latent of the whole (stacked) next observation"
            )
        return LatentTarget(observation_space, encoder, normalize_images)
    if isinstance(observation_space, (spaces.Box, *DISCRETE_SPACES)):
        return StateTarget(observation_space, normalize_images, stacked_frames=stacked_frames)
    raise ValueError(
        f"DiffRepSAC does not support {type(observation_space).__name__} observation spaces ({observation_space}): "
        f"the score model needs a next state it can diffuse. Supported: {SUPPORTED}"
    )


def _frame_count(stacked_frames: Any, space: spaces.Space, what: str) -> int:
    if isinstance(stacked_frames, bool) or not isinstance(stacked_frames, int) or stacked_frames < 1:
        raise ValueError(f"policy_kwargs['stacked_frames'] must be an int >= 1, got {stacked_frames!r}")
    if stacked_frames > 1 and not isinstance(space, spaces.Box):
        raise ValueError(f"policy_kwargs['stacked_frames']={stacked_frames} applies to Box entries; {what} is {space}")
    if stacked_frames > 1 and (space.shape is None or len(space.shape) != 1 or space.shape[0] % stacked_frames != 0):
        raise ValueError(
            f"policy_kwargs['stacked_frames']={stacked_frames} does not divide {what} of shape {space.shape} into "
            f"equal frames along a single axis (VecFrameStack of a 1-D observation)"
        )
    return stacked_frames


def _newest_frame(processed: th.Tensor, stacked_frames: int) -> th.Tensor:
    flat = processed.flatten(start_dim=1).float()
    return flat[:, flat.shape[1] - flat.shape[1] // stacked_frames :]


def _frozen_copy(encoder: nn.Module) -> nn.Module:
    """:return: A copy of ``encoder`` without gradient, in evaluation mode (a Polyak target)"""
    copied = copy.deepcopy(encoder)
    copied.requires_grad_(False)
    copied.train(False)
    return copied


def _standardised_latent(encoder: nn.Module, processed: th.Tensor) -> th.Tensor:
    """``LayerNorm(encoder(processed))`` without learnable parameters and without gradient, shape ``(B, features)``."""
    with th.no_grad():
        latent = encoder(processed).flatten(start_dim=1).float()
        return F.layer_norm(latent, (latent.shape[1],))


def _key_encoder(encoder: BaseFeaturesExtractor | None, key: str) -> nn.Module:
    """The part of ψ's ``Dict`` extractor that encodes ``key`` (``CombinedExtractor.extractors[key]``)."""
    extractors = getattr(encoder, "extractors", None)
    if not isinstance(extractors, nn.ModuleDict) or key not in extractors:
        raise ValueError(
            f"The image key {key!r} of the Dict observation is diffused as its latent from ψ's encoder for that key, "
            f"which needs a features extractor with one sub-extractor per key in `extractors` (SB3's CombinedExtractor, "
            f"the MultiInputPolicy default); got {type(encoder).__name__}. Or leave the key out of "
            f"policy_kwargs['diffusion_target_keys']"
        )
    return extractors[key]
