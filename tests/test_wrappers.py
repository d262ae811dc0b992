"""The velocity-masking POMDP wrapper and the registered -MaskedVel-v5 tasks."""

import gymnasium as gym
import numpy as np
import pytest

from sb3_diffrep.common.wrappers import MaskVelocityWrapper
from sb3_diffrep.envs import MASKED_VELOCITY_TASKS, base_env_id

# task: (coordinates of qpos left out of the observation, qpos entries kept)
SUPPORTED = {
    "HalfCheetah-v5": (1, 8),
    "Hopper-v5": (1, 5),
    "Walker2d-v5": (1, 8),
    "Ant-v5": (2, 13),
    "Humanoid-v5": (2, 22),
    "Swimmer-v5": (2, 3),
    "InvertedPendulum-v5": (0, 2),
}


@pytest.mark.parametrize("env_id", list(SUPPORTED))
def test_keeps_exactly_the_positions(env_id):
    skipped, kept = SUPPORTED[env_id]
    full = gym.make(env_id)
    masked = MaskVelocityWrapper(gym.make(env_id))
    assert masked.observation_space.shape == (kept,)
    full_obs, _ = full.reset(seed=3)
    obs, _ = masked.reset(seed=3)
    for _ in range(5):  # after a few steps the velocities are non-zero
        action = full.action_space.sample()
        full_obs, *_ = full.step(action)
        obs, *_ = masked.step(action)
    data = masked.unwrapped.data
    np.testing.assert_array_equal(obs, data.qpos[skipped:])  # every position, in order
    np.testing.assert_array_equal(obs, full_obs[:kept])
    # what is hidden starts with the joint velocities, and no velocity is left
    velocities = np.clip(data.qvel, -10, 10) if env_id == "Walker2d-v5" else data.qvel  # Walker2d-v5 clips them
    np.testing.assert_array_equal(full_obs[kept : kept + data.qvel.size], velocities)
    assert not np.any(np.isin(data.qvel[np.abs(data.qvel) > 1e-6], obs))
    assert masked.observation_space.contains(obs)


@pytest.mark.parametrize("env_id", ["Reacher-v5", "InvertedDoublePendulum-v5", "Pusher-v5", "Pendulum-v1"])
def test_unsupported_tasks_are_named(env_id):
    with pytest.raises(ValueError, match=env_id.split("-")[0]):
        MaskVelocityWrapper(gym.make(env_id))


def test_registered_pomdp_ids():
    assert base_env_id("Hopper-MaskedVel-v5") == "Hopper-v5" and base_env_id("Hopper-v5") == "Hopper-v5"
    for env_id, base_id in MASKED_VELOCITY_TASKS.items():
        env = gym.make(env_id)
        assert env.observation_space.shape == (SUPPORTED[base_id][1],), env_id
        obs, _ = env.reset(seed=0)
        assert obs.shape == env.observation_space.shape
    # env kwargs reach the wrapped task
    env = gym.make("Ant-MaskedVel-v5", include_cfrc_ext_in_observation=False)
    assert env.observation_space.shape == (13,)
