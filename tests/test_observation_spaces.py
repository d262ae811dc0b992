"""CnnPolicy (images), MultiInputPolicy (+ HER) and frame-stacked vector observations."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import HerReplayBuffer
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import FakeImageEnv
from stable_baselines3.common.vec_env import VecFrameStack

from sb3_diffrep import DiffRepSAC
from sb3_diffrep.common.diffusion_targets import DictStateTarget, LatentTarget, StateTarget
from tests.helpers import assert_her_round_trip, tiny_kwargs
from tests.goal_env import PointGoalEnv

IMAGE_POLICY_KWARGS = dict(features_extractor_kwargs=dict(features_dim=32))
HER_KWARGS = dict(
    replay_buffer_class=HerReplayBuffer, replay_buffer_kwargs=dict(n_sampled_goal=4, goal_selection_strategy="future")
)


def _image_env(channel_first: bool = False) -> FakeImageEnv:
    return FakeImageEnv(
        action_dim=2, screen_height=40, screen_width=40, n_channels=1, discrete=False, channel_first=channel_first
    )


def _cnn_model(buffer_size: int = 300, **options) -> DiffRepSAC:
    """A tiny CnnPolicy model on the synthetic image env; ``options`` are merged into :func:`tiny_kwargs`."""
    kwargs = tiny_kwargs(**options)
    kwargs["policy_kwargs"].update(IMAGE_POLICY_KWARGS)
    return DiffRepSAC("CnnPolicy", _image_env(), buffer_size=buffer_size, seed=0, **kwargs)


def _params(module):
    return [p.detach().clone() for p in module.parameters()]


@pytest.mark.parametrize("channel_first", [False, True])
def test_cnn_policy_trains_saves_and_loads(tmp_path, channel_first):
    model = DiffRepSAC(
        "CnnPolicy", _image_env(channel_first), buffer_size=600, seed=0, **tiny_kwargs(policy_kwargs=IMAGE_POLICY_KWARGS)
    )
    target = model.policy.diffusion_target
    assert isinstance(target, LatentTarget) and target.output_dim == 32
    encoder = model.representation.psi.features_extractor
    assert type(encoder).__name__ == "NatureCNN"
    # the target encoder is a frozen copy, outside every optimizer
    optimized = {id(p) for opt in (model.representation.optimizer, model.critic.optimizer, model.actor.optimizer)
                 for group in opt.param_groups for p in group["params"]}  # fmt: skip
    assert not optimized & {id(p) for p in target.encoder.parameters()}
    assert not any(p.requires_grad for p in target.encoder.parameters())
    model.learn(160)

    # the latent target is the standardised latent of the Polyak copy
    data = model.replay_buffer.sample(8)
    latent = target(data.next_observations)
    assert latent.shape == (8, 32) and not latent.requires_grad
    th.testing.assert_close(latent.mean(dim=1), th.zeros(8), atol=1e-5, rtol=0)

    observations = np.stack([model.observation_space.sample() for _ in range(4)])
    actions, _ = model.predict(observations, deterministic=True)
    model.save(tmp_path / "cnn.zip")
    loaded = DiffRepSAC.load(tmp_path / "cnn.zip", env=_image_env(channel_first))
    np.testing.assert_array_equal(loaded.predict(observations, deterministic=True)[0], actions)
    for a, b in zip(target.encoder.parameters(), loaded.policy.diffusion_target.encoder.parameters(), strict=True):
        assert th.equal(a, b)
    loaded.learn(50, reset_num_timesteps=False)


def test_target_encoder_is_a_polyak_copy():
    model = _cnn_model(encoder_tau=0.5, target_update_interval=1)
    model.learn(110)
    encoder, target_encoder = model.representation.psi.features_extractor, model.policy.target_encoder
    assert target_encoder is not None and target_encoder is not encoder
    before = _params(target_encoder)
    model.train(gradient_steps=1, batch_size=16)
    for old, new, online in zip(before, target_encoder.parameters(), encoder.parameters(), strict=True):
        th.testing.assert_close(new, 0.5 * old + 0.5 * online.detach())


@pytest.mark.parametrize("critic_trains_psi", [False, True])
def test_image_encoder_learns_from_the_representation_and_optionally_the_critic(critic_trains_psi):
    model = _cnn_model(representation_updates=0, critic_trains_psi=critic_trains_psi)
    model.learn(110)
    encoder = model.representation.psi.features_extractor
    before = _params(encoder)
    model.train(gradient_steps=2, batch_size=16)  # no representation update: only the critic can move the encoder
    assert any(not th.equal(a, b) for a, b in zip(before, encoder.parameters(), strict=True)) == critic_trains_psi
    losses = model.representation_learner.losses(model.replay_buffer.sample(16))
    model.representation.optimizer.zero_grad()
    losses["loss"].backward()
    assert all(p.grad is not None for p in encoder.parameters())


def test_image_replay_buffer_memory_optimization():
    model = _cnn_model(
        buffer_size=400, optimize_memory_usage=True, replay_buffer_kwargs=dict(handle_timeout_termination=False)
    )
    model.learn(150)
    buffer = model.replay_buffer
    assert buffer.optimize_memory_usage and not hasattr(buffer, "next_observations")  # s′ is read from s[t + 1]
    assert buffer.observations.dtype == np.uint8


def test_multi_input_policy_with_her_trains_saves_and_loads(tmp_path):
    env = PointGoalEnv()
    model = DiffRepSAC("MultiInputPolicy", env, seed=0, **HER_KWARGS, **tiny_kwargs())
    target = model.policy.diffusion_target
    assert isinstance(target, DictStateTarget) and target.keys == ["observation"] and target.output_dim == 4
    model.learn(200)
    # relabelled samples: the target is the next 'observation' entry, whatever goal HER substituted
    data = model.replay_buffer.sample(64, env=None)
    th.testing.assert_close(target(data.next_observations), data.next_observations["observation"].float())
    # ψ sees the goal: changing only the desired goal changes ψ (Q must depend on it)
    goal_shifted = {key: value.clone() for key, value in data.observations.items()}
    goal_shifted["desired_goal"] += 1.0
    with th.no_grad():
        assert not th.allclose(
            model.representation.psi(data.observations, data.actions), model.representation.psi(goal_shifted, data.actions)
        )

    assert_her_round_trip(model, PointGoalEnv, tmp_path, steps=50)


def test_custom_dict_target_keys():
    model = DiffRepSAC(
        "MultiInputPolicy",
        PointGoalEnv(),
        seed=0,
        **tiny_kwargs(policy_kwargs=dict(diffusion_target_keys=["observation", "achieved_goal"])),
    )
    assert model.policy.diffusion_target.output_dim == 6
    model.learn(150)


@pytest.mark.slow
def test_her_learns_the_point_goal_task():
    env = PointGoalEnv()
    model = DiffRepSAC(
        "MultiInputPolicy", env, seed=0, gamma=0.95, learning_rate=1e-3, learning_starts=300, batch_size=128,
        policy_kwargs=dict(net_arch=[64, 64], psi_dim=64, psi_net_arch=[64], score_net_arch=[64], critic_net_arch=[64]),
        **HER_KWARGS,
    )  # fmt: skip
    model.learn(4500)  # success 1.0 from 4000 steps on for seed 0 (SB3 SAC with the same settings: 2000)
    successes = []
    for episode in range(20):
        obs, _ = env.reset(seed=100 + episode)
        done = False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        successes.append(info["is_success"])
    assert np.mean(successes) >= 0.6


def _is_among(rows: th.Tensor, stored: th.Tensor) -> th.Tensor:
    """Which of ``rows`` (``(B, k)``) are exact copies of a row of ``stored`` (``(N, k)``)."""
    return (rows[:, None] == stored[None]).all(dim=-1).any(dim=-1)


def test_fetch_reach_with_her_relabels_goals_and_round_trips(tmp_path):
    from sb3_diffrep.envs import register_robotics_envs

    register_robotics_envs()
    env = gym.make("FetchReach-v4")
    model = DiffRepSAC("MultiInputPolicy", env, seed=0, buffer_size=1000, **HER_KWARGS, **tiny_kwargs())
    target = model.policy.diffusion_target
    assert target.keys == ["observation"] and target.output_dim == 10
    model.learn(150)  # 3 episodes of 50 steps
    assert model._n_updates == 50 and np.isfinite(model.logger.name_to_value["train/score_loss"])

    buffer = model.replay_buffer
    size = buffer.size()
    stored_desired = th.as_tensor(buffer.observations["desired_goal"][:size].reshape(-1, 3))
    stored_achieved = th.as_tensor(buffer.next_observations["achieved_goal"][:size].reshape(-1, 3))
    data = buffer.sample(200, env=None)
    desired = data.observations["desired_goal"]
    # HER relabelling: with n_sampled_goal=4, 4/5 of the 200 samples carry a future achieved goal as desired goal
    relabelled = ~_is_among(desired, stored_desired)
    assert 120 <= relabelled.sum().item() <= 160
    assert _is_among(desired[relabelled], stored_achieved).all()
    assert th.equal(data.next_observations["desired_goal"], desired)
    # the rewards are recomputed for the relabelled goals (reaching them gives successes random actions rarely get)
    rewards = env.unwrapped.compute_reward(data.next_observations["achieved_goal"].numpy(), desired.numpy(), None)
    np.testing.assert_array_equal(data.rewards.flatten().numpy(), rewards)
    assert (data.rewards[relabelled] == 0).any()
    # the diffused target is the next 'observation' entry only: it does not depend on the goals
    goal_shifted = {key: value + 1.0 if key != "observation" else value for key, value in data.next_observations.items()}
    th.testing.assert_close(target(data.next_observations), data.next_observations["observation"].float())
    th.testing.assert_close(target(goal_shifted), target(data.next_observations))

    obs, _ = env.reset(seed=1)
    actions, _ = model.predict(obs, deterministic=True)
    assert actions.shape == env.action_space.shape and env.action_space.contains(actions)
    batch = {key: np.stack([value, value]) for key, value in obs.items()}
    model.save(tmp_path / "fetch.zip")
    loaded = DiffRepSAC.load(tmp_path / "fetch.zip", env=gym.make("FetchReach-v4"))
    np.testing.assert_array_equal(loaded.predict(batch, deterministic=True)[0], model.predict(batch, deterministic=True)[0])
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], actions)


def test_frame_stack_is_detected_and_only_the_newest_frame_is_diffused(tmp_path):
    env = VecFrameStack(make_vec_env("Pendulum-v1", n_envs=1), n_stack=3)
    model = DiffRepSAC("MlpPolicy", env, seed=0, **tiny_kwargs())
    target = model.policy.diffusion_target
    assert isinstance(target, StateTarget) and model.policy.stacked_frames == 3 and target.output_dim == 3
    model.learn(150)
    data = model.replay_buffer.sample(16)
    th.testing.assert_close(target(data.next_observations), data.next_observations[:, -3:])
    # the next stacked observation repeats the newest two frames of the current one (so they are not diffused)
    not_done = data.dones.flatten() == 0
    th.testing.assert_close(data.next_observations[not_done, :6], data.observations[not_done, 3:])
    observations = data.observations[:4].numpy()
    model.save(tmp_path / "stacked.zip")
    loaded = DiffRepSAC.load(tmp_path / "stacked.zip", env=VecFrameStack(make_vec_env("Pendulum-v1", n_envs=1), n_stack=3))
    assert loaded.policy.stacked_frames == 3
    np.testing.assert_array_equal(
        loaded.predict(observations, deterministic=True)[0], model.predict(observations, deterministic=True)[0]
    )
    # an explicit value wins over the detected one
    explicit = DiffRepSAC("MlpPolicy", env, **tiny_kwargs(policy_kwargs=dict(stacked_frames=1)))
    assert explicit.policy.diffusion_target.output_dim == 9


def test_cnn_policy_rejects_stacked_frames():
    with pytest.raises(ValueError, match="stacked_frames"):
        DiffRepSAC("CnnPolicy", _image_env(), **tiny_kwargs(policy_kwargs=dict(stacked_frames=2, **IMAGE_POLICY_KWARGS)))
