"""
Sampling the learned one-step model of a Diff-SR model (:class:`~sb3_diffrep.DiffRepSAC`,
:class:`~sb3_diffrep.DiffRepCrossQ`): ``s′ ~ P(·|s, a)`` from the score
``∇ log P_β(s̃′|s,a) ≈ score_from_prediction(ψ(s,a)ᵀ ζ(s̃′, β))`` with the samplers of
:mod:`sb3_diffrep.common.sampling`. Training never samples (paper Sec. 3); this is for inspection.

Units. The score model is trained on what ``replay_buffer.sample(env=vec_normalize_env)`` returns: under
``VecNormalize``, normalised observations and the actions the policy scales to ``[-1, 1]``. Inputs in the env's units
are therefore normalised and scaled first, and samples are mapped back with the ``VecNormalize`` statistics.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.type_aliases import PyTorchObs
from stable_baselines3.common.vec_env import VecNormalize

from sb3_diffrep.common.buffers import one_step_transition
from sb3_diffrep.common.diffusion_targets import DictStateTarget, DiffusionTarget, LatentTarget, StateTarget
from sb3_diffrep.common.losses import score_from_prediction
from sb3_diffrep.common.noise_schedules import NoiseSchedule
from sb3_diffrep.common.torch_layers import evaluation_mode
from sb3_diffrep.common.sampling import INITS, SAMPLERS, ScoreFn, sample, sampling_levels


class DiffRepModel(Protocol):
    """What sampling reads of a Diff-SR model (``DiffRepSAC``, ``DiffRepCrossQ``, ``DiffRepTD3``: a
    :class:`~sb3_diffrep.common.algorithm.DiffRepAlgorithm`)."""

    representation: Any  # ψ and the score head (DiffRepRepresentation)
    policy: Any  # its diffusion_target, scale_action, set_training_mode
    diffusion_schedule: NoiseSchedule
    noise_scale: float
    score_target: str
    replay_buffer: ReplayBuffer | None
    n_envs: int
    _vec_normalize_env: VecNormalize | None
    observation_space: spaces.Space
    action_space: spaces.Space
    device: th.device


#: Transitions read from the replay buffer for the moments of ``init="moment-matched"``.
MOMENT_SAMPLES = 4096


def model_score_fn(model: DiffRepModel, psi: th.Tensor) -> ScoreFn:
    """
    The score function of the learned perturbed kernel for fixed conditions:
    ``∇_{s̃′} log P_β(s̃′|s,a) = score_from_prediction(h)`` with ``h = ψ(s,a)ᵀ ζ(s̃′, β)`` from the model's score head
    (bilinear or energy), for either ``score_target`` (``h ≈ σ·score`` or ``h ≈ −σ√(1 − ᾱ)·score``).

    :param model: The model
    :param psi: ψ(s, a) of each chain, shape ``(N, d)`` (conditions repeated ``n_samples`` times)
    :return: ``score_fn(x, levels, alpha_bar)`` for :mod:`sb3_diffrep.common.sampling`
    """
    head = model.representation.score_head

    def score_fn(x: th.Tensor, levels: th.Tensor, alpha_bar: th.Tensor) -> th.Tensor:
        prediction = head(psi, x, levels, alpha_bar)
        return score_from_prediction(prediction, alpha_bar, model.noise_scale, model.score_target)

    return score_fn


def target_moments(model: DiffRepModel) -> tuple[th.Tensor, th.Tensor]:
    """
    Mean ``m`` and covariance ``C`` of the diffusion targets (what the score model diffuses: those of the one-step
    ``s_{t+1}``, also with n-step returns) over up to ``MOMENT_SAMPLES`` transitions of the replay buffer, normalised as
    in training; the global numpy random state is restored afterwards, so that sampling leaves training unchanged.

    :param model: The model
    :return: ``(m (S,), C (S, S))``
    """
    buffer = model.replay_buffer
    if buffer is None or buffer.size() == 0:
        raise ValueError(
            "init='moment-matched' needs the diffusion targets' moments from the replay buffer, which is empty: "
            "train the model first (or load its replay buffer), or pass init='standard'"
        )
    state = np.random.get_state()
    try:
        data = buffer.sample(min(MOMENT_SAMPLES, buffer.size() * model.n_envs), env=model._vec_normalize_env)
    finally:
        np.random.set_state(state)
    next_observations, _ = one_step_transition(data)  # s_{t+1}, what the score model learns, also with n-step returns
    targets = model.policy.diffusion_target(next_observations).double()
    covariance = th.cov(targets.T).reshape(targets.shape[1], targets.shape[1]) if targets.shape[0] > 1 else None
    if covariance is None:
        covariance = th.zeros(targets.shape[1], targets.shape[1], dtype=th.float64, device=targets.device)
    return targets.mean(0).float(), covariance.float()


def sample_next_observations(
    model: DiffRepModel,
    observations: np.ndarray | dict[str, np.ndarray],
    actions: np.ndarray,
    n_samples: int = 16,
    sampler: str = "langevin",
    steps: int | None = None,
    init: str | None = None,
    seed: int | None = None,
    **sampler_kwargs: Any,
) -> np.ndarray | dict[str, np.ndarray]:
    """
    Sample next observations ``s′ ~ P(·|s, a)`` from the learned score ``ψ(s,a)ᵀ ζ(s̃′, β)`` with a reverse-time
    sampler of :mod:`sb3_diffrep.common.sampling` (training never samples; this inspects the one-step model).

    Inputs are in the env's units, as for ``predict``: observations as the env returns them (normalised here with
    the ``VecNormalize`` statistics when the model has one) and actions in the env's action space (scaled here to
    ``[-1, 1]`` by ``policy.scale_action``, as SB3 stores them). Returned samples are in the env's units too
    (un-normalised with the ``VecNormalize`` statistics), for what the score model diffuses:

    * vector observations: shape ``(batch, n_samples, *observation_shape)``; with ``stacked_frames`` > 1 only the
      newest frame, ``(batch, n_samples, frame_dim)``; discrete observations as their relaxed one-hot / 0/1 vector;
    * ``CnnPolicy``: the **latents of the target encoder** (the Polyak copy of ψ's encoder, standardised per
      sample) that the score model diffuses, ``(batch, n_samples, latent_dim)``: images are not generated;
    * ``Dict`` observations: a dict with the diffused keys only (``diffusion_target_keys``; for goal-conditioned
      envs ``observation``), each as above.

    :param model: The Diff-SR model (``DiffRepSAC``, ``DiffRepCrossQ``; the method's ``self``)
    :param observations: Observations ``s``, one or a batch (array, or dict of arrays for ``Dict`` spaces)
    :param actions: Actions ``a`` in the env's action space, shape ``(batch, *action_shape)`` or ``action_shape``
    :param n_samples: Samples per ``(s, a)`` pair (> 0)
    :param sampler: ``"langevin"`` (annealed Langevin with DDIM moves between levels) or ``"ancestral"`` (DDPM)
    :param steps: Number of noise levels visited, evenly spaced over the schedule (``None``: all of them). Cost per
        level, in score-head calls on ``batch · n_samples`` rows: ``steps_per_level + 1`` (Langevin, 3 by default),
        1 (ancestral)
    :param init: ``"standard"`` (``N(0, σ²I)``, exact only when the noisiest ``ᾱ ≈ 0``) or ``"moment-matched"``
        (the Gaussian with the moments of the noisiest perturbed law, from the replay buffer's diffusion targets;
        needed for low-noise schedules such as the default ``beta_cdf``). ``None``: ``"moment-matched"`` when the
        replay buffer holds transitions, ``"standard"`` otherwise
    :param seed: Seed of the sampler's own random generator (the global random states are left untouched)
    :param sampler_kwargs: Settings of the sampler, e.g. ``steps_per_level``, ``step_size`` (Langevin)
    :return: The samples (array, or dict of arrays for ``Dict`` observations)
    """
    if isinstance(n_samples, bool) or not isinstance(n_samples, int | np.integer) or n_samples <= 0:
        raise ValueError(f"n_samples must be an int > 0, got {n_samples!r}")
    if sampler not in SAMPLERS:
        raise ValueError(f"Unknown sampler {sampler!r}: expected one of {list(SAMPLERS)}")
    if init is None:
        buffer = model.replay_buffer
        init = "moment-matched" if buffer is not None and buffer.size() > 0 else "standard"
    if init not in INITS:
        raise ValueError(f"Unknown init {init!r}: expected one of {list(INITS)}")
    obs_tensor, action_tensor = _model_inputs(model, observations, actions)
    target = model.policy.diffusion_target
    schedule = model.diffusion_schedule
    generator = th.Generator(device=schedule.alpha_bar.device)  # its own stream: the global random states are untouched
    if seed is None:
        generator.seed()
    else:
        generator.manual_seed(int(seed))
    with evaluation_mode(model.policy), th.no_grad():
        mean, covariance = target_moments(model) if init == "moment-matched" else (None, None)
        psi = model.representation.psi(obs_tensor, action_tensor).repeat_interleave(int(n_samples), dim=0)
        samples = sample(
            sampler,
            model_score_fn(model, psi),
            schedule,
            (psi.shape[0], target.output_dim),
            levels=sampling_levels(schedule, steps),
            init=init,
            mean=mean,
            covariance=covariance,
            generator=generator,
            **sampler_kwargs,
        )
    samples_np = samples.cpu().numpy().reshape(-1, int(n_samples), target.output_dim)
    return _to_env_units(model, target, samples_np)


def _model_inputs(
    model: DiffRepModel, observations: np.ndarray | dict[str, np.ndarray], actions: np.ndarray
) -> tuple[PyTorchObs, th.Tensor]:
    """Observations normalised as in training (``VecNormalize``) and actions scaled to ``[-1, 1]``, as tensors."""
    space = model.observation_space
    if isinstance(space, spaces.Dict) != isinstance(observations, dict):
        raise ValueError(f"observations must be {'a dict' if isinstance(space, spaces.Dict) else 'an array'} for {space}")
    if isinstance(observations, dict):
        assert isinstance(space, spaces.Dict)
        missing = [key for key in space.spaces if key not in observations]
        if missing:
            raise ValueError(f"observations lacks the keys {missing} of the observation space {space}")
        observations = {key: np.asarray(observations[key]) for key in space.spaces}
        batch = _batch_size({key: (value, space[key]) for key, value in observations.items()})
    else:
        observations = np.asarray(observations)
        batch = _batch_size({"observations": (observations, space)})
    if model._vec_normalize_env is not None:
        observations = model._vec_normalize_env.normalize_obs(observations)
    obs_tensor, _ = model.policy.obs_to_tensor(observations)
    action_space = model.action_space
    assert isinstance(action_space, spaces.Box)
    actions = np.asarray(actions, dtype=np.float32)
    if actions.shape == action_space.shape:
        actions = actions[None]
    if actions.shape != (batch, *action_space.shape):
        expected = (batch, *action_space.shape)
        raise ValueError(f"actions must have shape {expected} (or {action_space.shape}), got {actions.shape}")
    scaled = model.policy.scale_action(actions)  # SB3 stores (and the score model reads) actions scaled to [-1, 1]
    return obs_tensor, th.as_tensor(scaled, dtype=th.float32, device=model.device)


def _batch_size(entries: dict[str, tuple[np.ndarray, spaces.Space]]) -> int:
    """The common batch size of observation entries; a ``ValueError`` naming the entry with an unexpected shape."""
    sizes = set()
    for name, (value, space) in entries.items():
        shape = tuple(space.shape or ())
        if isinstance(space, spaces.Box) and len(shape) == 3 and value.shape[-3:] == (shape[1], shape[2], shape[0]):
            shape = value.shape[-3:]  # channel-last image, transposed by obs_to_tensor as in predict
        if value.shape == shape:
            sizes.add(1)
        elif value.shape[1:] == shape:
            sizes.add(value.shape[0])
        else:
            raise ValueError(f"{name} has shape {value.shape}: expected {shape} or (batch, *{shape}) for {space}")
    if len(sizes) != 1:
        raise ValueError(f"observation entries have different batch sizes: {sorted(sizes)}")
    return sizes.pop()


def _to_env_units(model: DiffRepModel, target: DiffusionTarget, samples: np.ndarray) -> np.ndarray | dict[str, np.ndarray]:
    """Split diffusion-target samples ``(B, n, S)`` into the observation's parts, reshaped and un-normalised."""
    vec_normalize = model._vec_normalize_env
    if isinstance(target, LatentTarget):
        return samples  # latents of the target encoder: no env units
    if isinstance(target, StateTarget):
        rms = vec_normalize.obs_rms if vec_normalize is not None and vec_normalize.norm_obs else None
        return _vector_part(model.observation_space, target.stacked_frames, samples, rms, vec_normalize)
    assert isinstance(target, DictStateTarget) and isinstance(model.observation_space, spaces.Dict)
    result, start = {}, 0
    for key in target.keys:
        if key in target.encoders:
            dim = int(target.encoders[key].features_dim)  # type: ignore[arg-type]
            result[key] = samples[..., start : start + dim]
        else:
            space = model.observation_space[key]  # type: ignore[index]
            dim = int(spaces.flatdim(space)) // target.frames[key]
            key_rms = _key_rms(vec_normalize, key)
            result[key] = _vector_part(space, target.frames[key], samples[..., start : start + dim], key_rms, vec_normalize)
        start += dim
    return result


def _key_rms(vec_normalize: VecNormalize | None, key: str) -> RunningMeanStd | None:
    if vec_normalize is None or not vec_normalize.norm_obs or not isinstance(vec_normalize.obs_rms, dict):
        return None
    return vec_normalize.obs_rms.get(key) if key in (vec_normalize.norm_obs_keys or []) else None


def _vector_part(
    space: spaces.Space, frames: int, values: np.ndarray, rms: Any, vec_normalize: VecNormalize | None
) -> np.ndarray:
    """
    One vector entry ``(B, n, f)``: un-normalised with the statistics of its newest frame (the last ``f`` entries when
    ``VecNormalize`` saw the stacked observation), reshaped to one frame of ``space`` (discrete entries stay the
    relaxed one-hot / 0/1 vectors they are diffused as).
    """
    if isinstance(rms, RunningMeanStd) and vec_normalize is not None:
        dim = values.shape[-1]
        mean, var = np.ravel(rms.mean)[-dim:], np.ravel(rms.var)[-dim:]
        values = values * np.sqrt(var + vec_normalize.epsilon) + mean
    if isinstance(space, spaces.Box) and frames == 1:
        return values.reshape(*values.shape[:2], *space.shape).astype(space.dtype, copy=False)
    return values.astype(np.float32, copy=False)
