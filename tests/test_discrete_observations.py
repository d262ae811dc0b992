"""Discrete, MultiDiscrete and MultiBinary observations, alone, as Dict keys and with HER (BitFlippingEnv)."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import HerReplayBuffer
from stable_baselines3.common.envs import BitFlippingEnv
from stable_baselines3.common.preprocessing import preprocess_obs

from sb3_diffrep import DiffRepSAC
from sb3_diffrep.common.diffusion_targets import DictStateTarget, StateTarget
from sb3_diffrep.diffrep_sac.policies import DiffRepSACPolicy
from tests.helpers import assert_her_round_trip, tiny_kwargs

SPACES = [spaces.Discrete(4), spaces.MultiDiscrete([2, 3]), spaces.MultiBinary(5)]


class RandomObsEnv(gym.Env):
    """Random observations from ``observation_space``, a 1-D Box action, reward = the action, 20 steps."""

    def __init__(self, observation_space: spaces.Space) -> None:
        self.observation_space = observation_space
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self._steps = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.observation_space.seed(seed)
        self._steps = 0
        return self.observation_space.sample(), {}

    def step(self, action):
        self._steps += 1
        return self.observation_space.sample(), float(action[0]), False, self._steps >= 20, {}


class ChainEnv(gym.Env):
    """
    Positions 0..4 as a ``Discrete(5)`` observation, from 0: a positive action moves right, any other left (a wall at
    0); reward 1 and the end of the episode at 4, 20 steps at most. Deterministic transitions.
    """

    observation_space = spaces.Discrete(5)
    action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._position, self._steps = 0, 0
        return self._position, {}

    def step(self, action):
        self._position = min(self._position + 1, 4) if action[0] > 0 else max(self._position - 1, 0)
        self._steps += 1
        reached = self._position == 4
        return self._position, float(reached), reached, self._steps >= 20, {}


def _observations(model: DiffRepSAC, n: int = 8):
    """A batch of sampled observations, as the policy's tensors."""
    samples = [model.observation_space.sample() for _ in range(n)]
    if isinstance(model.observation_space, spaces.Dict):
        return model.policy.obs_to_tensor({key: np.stack([sample[key] for sample in samples]) for key in samples[0]})[0]
    return model.policy.obs_to_tensor(np.stack(samples))[0]


@pytest.mark.parametrize("space", SPACES, ids=lambda space: type(space).__name__)
def test_the_target_is_the_vector_the_actor_and_psi_read(space):
    model = DiffRepSAC("MlpPolicy", RandomObsEnv(space), seed=0, **tiny_kwargs())
    target = model.policy.diffusion_target
    assert isinstance(target, StateTarget) and target.output_dim == spaces.flatdim(space)
    observations = _observations(model)
    vector = target(observations)
    assert vector.shape == (8, spaces.flatdim(space)) and vector.dtype == th.float32
    th.testing.assert_close(vector, preprocess_obs(observations, space).flatten(start_dim=1).float())
    psi = model.representation.psi
    th.testing.assert_close(vector, psi.extract_features(observations, psi.features_extractor))
    th.testing.assert_close(vector, model.actor.extract_features(observations, model.actor.features_extractor))
    assert set(vector.unique().tolist()) <= {0.0, 1.0}
    if not isinstance(space, spaces.MultiBinary):  # one 1 per categorical component
        assert th.equal(vector.sum(dim=1), th.full((8,), float(np.size(getattr(space, "nvec", 1)))))


def _mean_score_loss(model: DiffRepSAC, batches: int = 20) -> float:
    """The score loss on fixed minibatches and noise draws (seeded), without training."""
    th.manual_seed(123)
    with th.no_grad():
        losses = [model.representation_learner.losses(model.replay_buffer.sample(64))["score_loss"] for _ in range(batches)]
    return float(th.stack(losses).mean())


def test_chain_with_discrete_states_is_learned():
    model = DiffRepSAC(
        "MlpPolicy", ChainEnv(), seed=0, **tiny_kwargs(learning_starts=200, gamma=0.9, ent_coef="auto_0.1", learning_rate=1e-3)
    )
    model.learn(200)  # warm-up only
    initial_loss = _mean_score_loss(model)
    model.learn(800, reset_num_timesteps=False)
    assert _mean_score_loss(model) < 0.6 * initial_loss
    env = ChainEnv()
    observation, _ = env.reset()
    for _ in range(4):
        action, _ = model.predict(np.array(observation), deterministic=True)
        observation, reward, terminated, _, _ = env.step(action)
    assert terminated and reward == 1.0  # straight to the goal


@pytest.mark.parametrize("space", SPACES, ids=lambda space: type(space).__name__)
def test_save_load_with_discrete_observations(tmp_path, space):
    model = DiffRepSAC("MlpPolicy", RandomObsEnv(space), seed=0, **tiny_kwargs()).learn(130)
    observations = np.stack([space.sample() for _ in range(4)])
    expected, _ = model.predict(observations, deterministic=True)
    model.save(tmp_path / "model.zip")
    loaded = DiffRepSAC.load(tmp_path / "model.zip", env=RandomObsEnv(space))
    np.testing.assert_array_equal(loaded.predict(observations, deterministic=True)[0], expected)
    loaded.learn(30, reset_num_timesteps=False)
    model.policy.save(tmp_path / "policy.pt")
    policy = DiffRepSACPolicy.load(tmp_path / "policy.pt")
    np.testing.assert_array_equal(policy.predict(observations, deterministic=True)[0], expected)


def test_dict_with_discrete_keys(tmp_path):
    space = spaces.Dict(position=spaces.Discrete(3), switches=spaces.MultiBinary(2), velocity=spaces.Box(-1, 1, (2,)))
    model = DiffRepSAC("MultiInputPolicy", RandomObsEnv(space), seed=0, **tiny_kwargs())
    target = model.policy.diffusion_target
    assert isinstance(target, DictStateTarget) and target.output_dim == 3 + 2 + 2
    observations = _observations(model, 6)
    processed = preprocess_obs(observations, space)
    th.testing.assert_close(target(observations), th.cat([processed[key].flatten(start_dim=1) for key in target.keys], 1))
    model.learn(130)
    model.save(tmp_path / "model.zip")
    loaded = DiffRepSAC.load(tmp_path / "model.zip", env=RandomObsEnv(space))
    batch = {key: value[None] for key, value in space.sample().items()}
    np.testing.assert_array_equal(loaded.predict(batch, deterministic=True)[0], model.predict(batch, deterministic=True)[0])
    loaded.learn(30, reset_num_timesteps=False)


def test_her_with_bit_flipping_saves_and_loads(tmp_path):
    def make_env() -> BitFlippingEnv:
        return BitFlippingEnv(n_bits=4, continuous=True, max_steps=4)

    her = dict(replay_buffer_class=HerReplayBuffer, replay_buffer_kwargs=dict(n_sampled_goal=2))
    model = DiffRepSAC("MultiInputPolicy", make_env(), buffer_size=1000, seed=0, **her, **tiny_kwargs())
    target = model.policy.diffusion_target
    assert isinstance(model.observation_space["observation"], spaces.MultiBinary)
    assert isinstance(target, DictStateTarget) and target.keys == ["observation"] and target.output_dim == 4
    model.learn(150)
    data = model.replay_buffer.sample(32, env=None)
    th.testing.assert_close(target(data.next_observations), data.next_observations["observation"].float())
    assert_her_round_trip(model, make_env, tmp_path)
