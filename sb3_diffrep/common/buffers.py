"""
n-step returns for the critic, one-step transitions for the score model, from the same sample.

SB3's ``NStepReplayBuffer`` (``n_steps > 1``) returns ``s_{t+k}`` as the next observation and the k-step discounted
return as the reward (k ≤ n, cut at an episode end), which is what the critic's target needs. The score model learns
``P(s_{t+1}|s_t, a_t)`` and the reward head ``r_t``: one-step quantities. :class:`OneStepNStepReplayBuffer` returns both
for the same sampled transitions, so that the representation updates and the critic update of a gradient step see the
same ``(s_t, a_t)``.

Every one of these buffers stores one-step transitions ``(s_t, a_t, r_t, s_{t+1})``: ``n`` and ``γ`` enter only at
sampling. A loaded buffer is therefore made to sample as the model's own one by changing its class and ``(n, γ)``
(:func:`sample_as`), without loss.
"""

from __future__ import annotations

import warnings
from typing import NamedTuple, cast

import numpy as np
import torch as th
from stable_baselines3.common.buffers import NStepReplayBuffer, ReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize

__all__ = ["NStepSamples", "OneStepNStepReplayBuffer", "one_step_transition", "read_one_step", "sample_as"]


class NStepSamples(NamedTuple):
    """``ReplayBufferSamples`` of an n-step buffer (the critic's fields) plus the one-step next observation and reward."""

    observations: th.Tensor
    actions: th.Tensor
    next_observations: th.Tensor  # s_{t+k}, k ≤ n
    dones: th.Tensor
    rewards: th.Tensor  # Σ_{i<k} γ^i r_{t+i}
    discounts: th.Tensor | None  # γ^k
    one_step_next_observations: th.Tensor  # s_{t+1} (the terminal observation at an episode end)
    one_step_rewards: th.Tensor  # r_t


class OneStepNStepReplayBuffer(NStepReplayBuffer):
    """
    SB3's ``NStepReplayBuffer`` whose samples (:class:`NStepSamples`) also carry the one-step next observation and
    reward of each sampled transition, normalised as the rest under ``VecNormalize``. It stores nothing more and draws
    the same random numbers, so its n-step part is SB3's, sample for sample.
    """

    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None) -> NStepSamples:  # type: ignore[override]
        state = np.random.get_state()
        samples = super()._get_samples(batch_inds, env)
        after = np.random.get_state()
        np.random.set_state(state)
        env_indices = np.random.randint(0, self.n_envs, size=batch_inds.shape)  # the draw the n-step sample made first
        np.random.set_state(after)
        next_observations = self._normalize_obs(self.next_observations[batch_inds, env_indices], env)
        rewards = self._normalize_reward(self.rewards[batch_inds, env_indices].reshape(-1, 1), env)
        return NStepSamples(*samples, self.to_torch(next_observations), self.to_torch(rewards))  # type: ignore[arg-type]


def one_step_transition(replay_data: ReplayBufferSamples | NStepSamples) -> tuple[th.Tensor, th.Tensor]:
    """:return: ``(s_{t+1}, r_t)`` of a sample: its one-step fields for an n-step sample, else its own"""
    if isinstance(replay_data, NStepSamples):
        return replay_data.one_step_next_observations, replay_data.one_step_rewards
    return replay_data.next_observations, replay_data.rewards  # type: ignore[return-value]


#: The buffer classes whose returns :func:`sample_as` converts: they store the same one-step transitions.
CONVERTIBLE: tuple[type[ReplayBuffer], ...] = (ReplayBuffer, OneStepNStepReplayBuffer)


def _returns(buffer: ReplayBuffer) -> tuple[int, float] | None:
    """:return: ``(n, γ)`` of the n-step returns a buffer samples, ``None`` for one-step returns"""
    return (buffer.n_steps, buffer.gamma) if isinstance(buffer, NStepReplayBuffer) else None


def _settings(returns: tuple[int, float] | None) -> str:
    """:return: The model settings that sample ``returns``"""
    return "n_steps=1" if returns is None else f"n_steps={returns[0]}, gamma={returns[1]}"


def read_one_step(buffer: ReplayBuffer, owner: str, where: str, hint: str) -> ReplayBuffer:
    """
    Make the one-step transitions of a buffer readable by the score model: SB3's ``NStepReplayBuffer`` becomes a
    :class:`OneStepNStepReplayBuffer` (it stores them: nothing changes but the class); another ``NStepReplayBuffer``
    subclass, whose samples carry none, is refused.

    :param buffer: The buffer (changed in place)
    :param owner: The algorithm's name, for the message
    :param where: Which buffer, for the message (``"its replay buffer"``, ``"the replay buffer of <file>"``)
    :param hint: What to do instead, for the message
    :return: ``buffer``
    :raises ValueError: For another ``NStepReplayBuffer`` subclass
    """
    if isinstance(buffer, NStepReplayBuffer) and not isinstance(buffer, OneStepNStepReplayBuffer):
        if type(buffer) is not NStepReplayBuffer:
            raise ValueError(
                f"{owner} cannot read one-step transitions from {where}: it is a {type(buffer).__name__}, whose samples "
                f"carry none (the score model learns P(s_(t+1)|s, a); an n-step buffer returns s_(t+n)). {hint}"
            )
        buffer.__class__ = OneStepNStepReplayBuffer  # s_{t+1}, r_t are stored: the score model's, beside SB3's sample
    return buffer


def sample_as(loaded: ReplayBuffer, own: ReplayBuffer | None, source: str, owner: str) -> ReplayBuffer:
    """
    A loaded replay buffer (``load_replay_buffer``) made to sample as the model's own buffer ``own``: the score model
    the one-step ``(s_{t+1}, r_t)`` (:func:`read_one_step`), the critic the returns of the model's ``(n, γ)``. Since the
    buffers of :data:`CONVERTIBLE` (and SB3's ``NStepReplayBuffer``) store one-step transitions, changing the class and
    ``(n, γ)`` loses nothing: a buffer whose returns differ from ``own``'s takes ``own``'s (with a warning). A
    ``ValueError`` for what cannot be converted: another ``NStepReplayBuffer`` subclass, another class whose returns
    differ from ``own``'s, a ``ReplayBuffer`` with ``optimize_memory_usage`` (no ``NStepReplayBuffer``) for n-step
    returns.

    :param loaded: The loaded buffer (changed in place)
    :param own: The model's buffer before loading (``None``: only the one-step transitions are made readable)
    :param source: The file it was loaded from, for messages
    :param owner: The algorithm's name, for messages
    :return: ``loaded``
    """
    name = type(loaded).__name__
    hint = f"Save SB3's NStepReplayBuffer or a {OneStepNStepReplayBuffer.__name__} instead"
    read_one_step(loaded, owner, f"the replay buffer of {source}", hint)
    if own is None:
        return loaded
    found, wanted = _returns(loaded), _returns(own)
    if found == wanted:
        return loaded
    if type(loaded) not in CONVERTIBLE or type(own) not in CONVERTIBLE:
        raise ValueError(
            f"The replay buffer of {source} ({name}, {_settings(found)}) cannot sample as this model's "
            f"{type(own).__name__} ({_settings(wanted)}): only {', '.join(cls.__name__ for cls in CONVERTIBLE)} and SB3's "
            f"NStepReplayBuffer convert. Load it into a model with {_settings(found)}"
        )
    if wanted is not None and loaded.optimize_memory_usage:
        raise ValueError(
            f"The replay buffer of {source} ({name}) has optimize_memory_usage=True, which n-step returns "
            f"({_settings(wanted)}, this model's) do not support: load it into a model with n_steps=1"
        )
    if wanted is None:
        loaded.__class__ = ReplayBuffer
        for attribute in ("n_steps", "gamma"):
            delattr(loaded, attribute)
    else:
        n_step = cast(OneStepNStepReplayBuffer, loaded)
        n_step.__class__ = OneStepNStepReplayBuffer
        n_step.n_steps, n_step.gamma = wanted
    warnings.warn(
        f"The replay buffer of {source} ({name}) sampled the returns of {_settings(found)}; it now samples those of "
        f"this model's {_settings(wanted)} (the stored one-step transitions are unchanged)",
        stacklevel=3,
    )
    return loaded
