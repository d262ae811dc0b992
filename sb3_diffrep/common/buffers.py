"""
n-step returns for the critic, one-step transitions for the score model, from the same sample.

SB3's ``NStepReplayBuffer`` (``n_steps > 1``) returns ``s_{t+k}`` as the next observation and the k-step discounted
return as the reward (k ≤ n, cut at an episode end), which is what the critic's target needs. The score model learns
``P(s_{t+1}|s_t, a_t)`` and the reward head ``r_t``: one-step quantities. :class:`OneStepNStepReplayBuffer` returns both
for the same sampled transitions, so that the representation updates and the critic update of a gradient step see the
same ``(s_t, a_t)``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch as th
from stable_baselines3.common.buffers import NStepReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize

__all__ = ["NStepSamples", "OneStepNStepReplayBuffer", "one_step_transition"]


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
