"""n-step buffers (#39): a loaded buffer samples as the model's own (the score model its one-step transitions, the
critic the model's n-step returns) or is refused, and the moment-matched sampler start reads one-step transitions."""

from pathlib import Path

import numpy as np
import pytest
import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import NStepReplayBuffer, ReplayBuffer

from sb3_diffrep import DiffRepSAC
from sb3_diffrep.common.buffers import OneStepNStepReplayBuffer, one_step_transition
from sb3_diffrep.common.model_sampling import MOMENT_SAMPLES, target_moments
from tests.helpers import tiny_kwargs

#: Env steps the producing models collect: no gradient step (learning_starts is larger), one episode end (at 200).
STEPS = 260


class _OtherNStepBuffer(NStepReplayBuffer):
    """An n-step buffer of a user's, whose samples carry no one-step transitions."""


class _OtherBuffer(ReplayBuffer):
    """A one-step buffer of a user's: what it samples is its own."""


def _saved_buffer(tmp_path: Path, **sac_kwargs) -> tuple[Path, ReplayBuffer]:
    """:return: The file of the replay buffer of an SB3 ``SAC`` that collected ``STEPS`` random steps, and the buffer"""
    model = SAC("MlpPolicy", "Pendulum-v1", seed=0, learning_starts=10 * STEPS, policy_kwargs=dict(net_arch=[8]), **sac_kwargs)
    model.learn(STEPS)
    path = tmp_path / "buffer.pkl"
    model.save_replay_buffer(path)
    assert model.replay_buffer is not None
    return path, model.replay_buffer


def _model(**kwargs) -> DiffRepSAC:
    return DiffRepSAC("MlpPolicy", "Pendulum-v1", seed=1, **tiny_kwargs(**kwargs))


def _assert_same_transitions(loaded: ReplayBuffer, saved: ReplayBuffer) -> None:
    """The stored one-step transitions of ``loaded`` are those of ``saved``: the conversion lost nothing."""
    assert (loaded.pos, loaded.full) == (saved.pos, saved.full)
    for field in ("observations", "actions", "next_observations", "rewards", "dones", "timeouts"):
        np.testing.assert_array_equal(getattr(loaded, field), getattr(saved, field), err_msg=field)


def test_sb3_n_step_buffer_loads_with_one_step_transitions_for_the_score_model(tmp_path):
    path, saved = _saved_buffer(tmp_path, n_steps=3)
    assert type(saved) is NStepReplayBuffer
    model = _model(n_steps=3)
    model.load_replay_buffer(path)
    buffer = model.replay_buffer
    assert isinstance(buffer, OneStepNStepReplayBuffer) and (buffer.n_steps, buffer.gamma) == (3, model.gamma)
    _assert_same_transitions(buffer, saved)
    state = np.random.get_state()
    batch = model._sample(64)  # the minibatch of a gradient step
    np.random.set_state(state)
    indices = np.random.randint(0, buffer.size(), size=64)  # its draw (one env)
    next_observations, rewards = one_step_transition(batch)  # what the score model and the reward head learn
    assert th.equal(next_observations, buffer.to_torch(saved.next_observations[indices, 0]))  # s_{t+1}
    assert th.equal(rewards, buffer.to_torch(saved.rewards[indices, 0].reshape(-1, 1)))  # r_t
    np.random.set_state(state)
    reference = NStepReplayBuffer._get_samples(saved, np.random.randint(0, buffer.size(), size=64))
    for field in ("observations", "actions", "next_observations", "dones", "rewards", "discounts"):
        assert th.equal(getattr(batch, field), getattr(reference, field)), field  # the critic's: SAC's n-step sample
    assert not th.equal(batch.next_observations, next_observations)  # s_{t+3} is not s_{t+1}
    diffused = []
    target = model.representation_learner.diffusion_target
    model.representation_learner.diffusion_target = lambda observations: diffused.append(observations) or target(observations)
    model.representation_learner.losses(batch)
    assert len(diffused) == 1 and diffused[0] is next_observations


@pytest.mark.parametrize(
    "saved_by, model_kwargs, returns",
    [
        (dict(), dict(n_steps=3), (3, 0.99)),  # a one-step buffer into an n-step model: the model's n-step returns
        (dict(n_steps=5, gamma=0.9), dict(n_steps=3), (3, 0.99)),  # another n and γ: the model's
        (dict(n_steps=3), dict(), None),  # an n-step buffer into a one-step model: one-step returns, s_{t+1}
    ],
)
def test_loaded_buffer_takes_the_returns_of_the_model(tmp_path, saved_by, model_kwargs, returns):
    path, saved = _saved_buffer(tmp_path, **saved_by)
    model = _model(**model_kwargs)
    with pytest.warns(UserWarning, match="buffer.pkl .* now samples those of this model's"):
        model.load_replay_buffer(path)
    buffer = model.replay_buffer
    _assert_same_transitions(buffer, saved)
    if returns is None:
        assert type(buffer) is ReplayBuffer and not hasattr(buffer, "n_steps") and not hasattr(buffer, "gamma")
        state = np.random.get_state()
        batch = model._sample(64)
        np.random.set_state(state)
        indices = np.random.randint(0, buffer.size(), size=64)
        assert batch.discounts is None  # the critic's target takes γ
        assert th.equal(batch.next_observations, buffer.to_torch(saved.next_observations[indices, 0]))  # s_{t+1}
    else:
        assert type(buffer) is OneStepNStepReplayBuffer and (buffer.n_steps, buffer.gamma) == returns
        n, gamma = returns
        discounts = model._sample(256).discounts.unique()  # γ^k, k ≤ n (k < n before an episode end)
        assert th.allclose(discounts.min(), th.tensor(gamma**n)) and th.allclose(discounts.max(), th.tensor(gamma))


def test_loaded_buffer_of_the_same_returns_loads_quietly(tmp_path, recwarn):
    model = _model(n_steps=3, learning_starts=10 * STEPS)
    model.learn(STEPS)
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    loaded = _model(n_steps=3)
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    assert type(loaded.replay_buffer) is OneStepNStepReplayBuffer and loaded.replay_buffer.n_steps == 3
    _assert_same_transitions(loaded.replay_buffer, model.replay_buffer)
    assert not [warning for warning in recwarn if "now samples" in str(warning.message)]


@pytest.mark.parametrize(
    "saved_by, model_kwargs, match",
    [
        (
            dict(replay_buffer_class=_OtherNStepBuffer, replay_buffer_kwargs=dict(n_steps=3)),
            dict(n_steps=3),
            "_OtherNStepBuffer, whose samples",
        ),
        (dict(replay_buffer_class=_OtherBuffer), dict(n_steps=3), r"_OtherBuffer, n_steps=1\) cannot sample as"),
        (
            dict(optimize_memory_usage=True, replay_buffer_kwargs=dict(handle_timeout_termination=False)),
            dict(n_steps=3),
            r"\(ReplayBuffer\) has optimize_memory_usage=True",
        ),
    ],
)
def test_unconvertible_buffer_is_refused_and_the_model_keeps_its_own(tmp_path, saved_by, model_kwargs, match):
    path, _ = _saved_buffer(tmp_path, **saved_by)
    model = _model(**model_kwargs)
    own = model.replay_buffer
    with pytest.raises(ValueError, match=f"buffer.pkl.*{match}"):
        model.load_replay_buffer(path)
    assert model.replay_buffer is own


def test_moment_matched_init_reads_the_one_step_next_observations():
    model = _model(n_steps=3, learning_starts=10 * STEPS)
    model.learn(STEPS)  # no gradient step: the buffer only
    buffer = model.replay_buffer
    assert isinstance(buffer, OneStepNStepReplayBuffer)
    with th.no_grad():
        mean, covariance = target_moments(model)  # restores the random state
        indices = np.random.randint(0, buffer.size(), size=min(MOMENT_SAMPLES, buffer.size()))  # its draw (one env)
        one_step = model.policy.diffusion_target(buffer.to_torch(buffer.next_observations[indices, 0])).double()  # s_{t+1}
        n_step = model.policy.diffusion_target(NStepReplayBuffer._get_samples(buffer, indices).next_observations).double()
    th.testing.assert_close(mean, one_step.mean(0).float())
    th.testing.assert_close(covariance, th.cov(one_step.T).float())
    assert not th.allclose(mean, n_step.mean(0).float()) and not th.allclose(covariance, th.cov(n_step.T).float())
