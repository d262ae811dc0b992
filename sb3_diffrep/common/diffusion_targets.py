"""
What the score model diffuses: the vector ``s′`` whose conditional law ``P(s′|s,a)`` ψ(s,a) has to explain.

* :class:`StateTarget` (vector ``Box`` observations): the preprocessed next observation, flattened. With
  ``stacked_frames = L`` (observations stacked by ``VecFrameStack``, newest frame last) only the newest frame of
  ``s′`` is diffused: the older ``L − 1`` frames are copies of frames already in ``s`` and carry no information
  about the transition.
* :class:`DictStateTarget` (``Dict`` observations): the concatenation of some keys of the next observation.
  For goal-conditioned envs (``observation``, ``achieved_goal``, ``desired_goal``) the default is ``observation``
  only: the transition law does not depend on the goal, so relabelling goals (HER) leaves the target valid.
* :class:`LatentTarget` (image observations): the next observation's latent from a Polyak-averaged copy of ψ's
  image encoder (the authors' image design diffuses an encoder latent of the next frame), standardised per sample
  so that its scale cannot shrink towards zero.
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


def _check_vector_space(name: str, space: spaces.Space) -> spaces.Box:
    if not isinstance(space, spaces.Box) or is_image_space(space, check_channels=False):
        kind = "an image" if isinstance(space, spaces.Box) else type(space).__name__
        raise ValueError(
            f"The diffusion target {name} must be a vector Box space, got {kind} ({space}); DiffRepSAC diffuses "
            f"continuous states (vector Box observations, or the vector Box keys of a Dict observation chosen with "
            f"policy_kwargs['diffusion_target_keys']) and the encoder latent of image observations"
        )
    return space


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


class StateTarget(DiffusionTarget):
    """
    The preprocessed, flattened next observation (its newest frame when observations are frame-stacked).

    :param observation_space: A vector ``Box`` space
    :param normalize_images: Unused for vector spaces
    :param stacked_frames: Number ``L`` of frames stacked along the last axis (``VecFrameStack``)
    """

    def __init__(self, observation_space: spaces.Space, normalize_images: bool = True, stacked_frames: int = 1) -> None:
        super().__init__(observation_space, normalize_images)
        space = _check_vector_space("(the observation)", observation_space)
        self.stacked_frames = _frame_count(stacked_frames, space, "the observation")
        self.output_dim = int(spaces.flatdim(space)) // self.stacked_frames

    def forward(self, next_obs: PyTorchObs) -> th.Tensor:
        processed = self._preprocess(next_obs)
        return _newest_frame(processed, self.stacked_frames)


class DictStateTarget(DiffusionTarget):
    """
    Concatenation of the flattened, preprocessed next-observation entries ``keys`` (each entry's newest frame).

    :param observation_space: A ``Dict`` space
    :param normalize_images: Unused for vector entries
    :param keys: The keys to diffuse (vector ``Box`` entries); ``None``: ``["observation"]`` for goal-conditioned
        spaces, every key otherwise
    :param stacked_frames: Number ``L`` of frames stacked along the last axis of each entry
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        normalize_images: bool = True,
        keys: list[str] | None = None,
        stacked_frames: int = 1,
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
        dims = []
        for key in self.keys:
            space = _check_vector_space(f"key {key!r}", observation_space.spaces[key])
            dims.append(int(spaces.flatdim(space)) // _frame_count(stacked_frames, space, f"key {key!r}"))
        self.output_dim = sum(dims)

    def forward(self, next_obs: PyTorchObs) -> th.Tensor:
        assert isinstance(next_obs, dict)
        processed = self._preprocess({key: next_obs[key] for key in self.keys})
        return th.cat([_newest_frame(processed[key], self.stacked_frames) for key in self.keys], dim=1)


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
        self.encoder = copy.deepcopy(encoder)
        self.encoder.requires_grad_(False)
        self.encoder.train(False)
        self.output_dim = int(encoder.features_dim)

    def forward(self, next_obs: PyTorchObs) -> th.Tensor:
        with th.no_grad():
            latent = self.encoder(self._preprocess(next_obs))
            return F.layer_norm(latent.flatten(start_dim=1).float(), (self.output_dim,))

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
    The diffusion target of an observation space: latent (images), dict entries (``Dict``) or state (vector ``Box``).

    :param observation_space: Observation space of the env
    :param encoder: ψ's features extractor (copied for image targets)
    :param normalize_images: Whether images are divided by 255
    :param keys: ``Dict`` keys to diffuse (``None``: see :func:`default_target_keys`)
    :param stacked_frames: Frames stacked along the last axis of vector observations (newest last)
    :return: The target module
    """
    if keys is not None and not isinstance(observation_space, spaces.Dict):
        raise ValueError(f"policy_kwargs['diffusion_target_keys'] needs a Dict observation space, got {observation_space}")
    if isinstance(observation_space, spaces.Dict):
        return DictStateTarget(observation_space, normalize_images, keys=keys, stacked_frames=stacked_frames)
    if isinstance(observation_space, spaces.Box) and is_image_space(observation_space, check_channels=False):
        if stacked_frames != 1:
            raise ValueError(
                "policy_kwargs['stacked_frames'] applies to vector observations; image observations diffuse the "
                "encoder latent of the whole (stacked) next observation"
            )
        return LatentTarget(observation_space, encoder, normalize_images)
    if isinstance(observation_space, spaces.Box):
        return StateTarget(observation_space, normalize_images, stacked_frames=stacked_frames)
    raise ValueError(
        f"DiffRepSAC does not support {type(observation_space).__name__} observation spaces ({observation_space}): "
        f"the score model needs a continuous next state to diffuse. Supported: vector Box (MlpPolicy), image Box "
        f"(CnnPolicy) and Dict with vector Box entries to diffuse (MultiInputPolicy)"
    )


def _frame_count(stacked_frames: Any, space: spaces.Box, what: str) -> int:
    if isinstance(stacked_frames, bool) or not isinstance(stacked_frames, int) or stacked_frames < 1:
        raise ValueError(f"policy_kwargs['stacked_frames'] must be an int >= 1, got {stacked_frames!r}")
    if stacked_frames > 1 and (len(space.shape) != 1 or space.shape[0] % stacked_frames != 0):
        raise ValueError(
            f"policy_kwargs['stacked_frames']={stacked_frames} does not divide {what} of shape {space.shape} into "
            f"equal frames along a single axis (VecFrameStack of a 1-D observation)"
        )
    return stacked_frames


def _newest_frame(processed: th.Tensor, stacked_frames: int) -> th.Tensor:
    flat = processed.flatten(start_dim=1).float()
    return flat[:, flat.shape[1] - flat.shape[1] // stacked_frames :]
