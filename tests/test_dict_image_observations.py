"""Image entries inside ``Dict`` observations (``{"img": uint8 image, "vec": Box}``, and HER with an image observation)."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import HerReplayBuffer
from stable_baselines3.common.preprocessing import preprocess_obs
from torch.nn import functional as F

from sb3_diffrep import DiffRepSAC
from sb3_diffrep.common.diffusion_targets import DictStateTarget
from tests.goal_env import PointGoalEnv
from tests.helpers import assert_her_round_trip, tiny_kwargs

SIDE = 36
IMAGE_KWARGS = dict(features_extractor_kwargs=dict(cnn_output_dim=8))


class ImageVectorEnv(gym.Env):
    """``{"img": a 36×36×1 image with a bright column at the position, "vec": (position, velocity)}``, 20 steps."""

    observation_space = spaces.Dict(
        img=spaces.Box(0, 255, (SIDE, SIDE, 1), np.uint8), vec=spaces.Box(-np.inf, np.inf, (2,), np.float32)
    )
    action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._state, self._steps = np.zeros(2, np.float32), 0
        return self._obs(), {}

    def _obs(self) -> dict[str, np.ndarray]:
        image = np.zeros((SIDE, SIDE, 1), np.uint8)
        image[:, int(np.clip((self._state[0] + 1) / 2 * (SIDE - 1), 0, SIDE - 1))] = 255
        return {"img": image, "vec": self._state.copy()}

    def step(self, action):
        velocity = 0.8 * self._state[1] + 0.1 * float(action[0])
        self._state = np.array([np.clip(self._state[0] + velocity, -1, 1), velocity], np.float32)
        self._steps += 1
        return self._obs(), -abs(float(self._state[0]) - 0.5), False, self._steps >= 20, {}


class ImageGoalEnv(PointGoalEnv):
    """:class:`PointGoalEnv` whose ``observation`` is a 36×36×1 image of the point (the goals stay 2-D vectors)."""

    def __init__(self) -> None:
        super().__init__()
        self.observation_space = spaces.Dict(
            observation=spaces.Box(0, 255, (SIDE, SIDE, 1), np.uint8),
            achieved_goal=self.observation_space["achieved_goal"],
            desired_goal=self.observation_space["desired_goal"],
        )

    def _obs(self) -> dict[str, np.ndarray]:
        obs = super()._obs()
        image = np.zeros((SIDE, SIDE, 1), np.uint8)
        row, column = (np.clip((self._state[:2] + 1) / 2 * (SIDE - 1), 0, SIDE - 1)).astype(int)
        image[row, column] = 255
        obs["observation"] = image
        return obs


def _model(env: gym.Env | None = None, **options) -> DiffRepSAC:
    kwargs = tiny_kwargs(**options)
    kwargs["policy_kwargs"].update(IMAGE_KWARGS)
    return DiffRepSAC("MultiInputPolicy", env or ImageVectorEnv(), buffer_size=400, seed=0, **kwargs)


def _batch(model: DiffRepSAC, n: int = 6) -> dict[str, th.Tensor]:
    samples = [model.observation_space.sample() for _ in range(n)]
    return model.policy.obs_to_tensor({key: np.stack([sample[key] for sample in samples]) for key in samples[0]})[0]


def _copy(module: th.nn.Module) -> list[th.Tensor]:
    return [param.detach().clone() for param in module.parameters()]


def test_image_key_is_diffused_as_the_latent_of_a_frozen_copy_next_to_the_vector_key():
    model = _model()
    target = model.policy.diffusion_target
    assert isinstance(target, DictStateTarget) and target.keys == ["img", "vec"] and target.image_keys == ["img"]
    assert target.output_dim == 8 + 2
    online = model.representation.psi.features_extractor.extractors["img"]
    copied = target.encoders["img"]
    assert model.policy.target_encoder is target.encoders and copied is not online
    assert all(th.equal(a, b) for a, b in zip(_copy(online), copied.parameters(), strict=True))
    optimized = {id(p) for opt in (model.representation.optimizer, model.critic.optimizer, model.actor.optimizer)
                 for group in opt.param_groups for p in group["params"]}  # fmt: skip
    assert not optimized & {id(p) for p in copied.parameters()} and not any(p.requires_grad for p in copied.parameters())
    model.policy.set_training_mode(True)
    model.policy.train(True)
    assert not any(module.training for module in copied.modules())

    observations = _batch(model)
    processed = preprocess_obs(observations, model.observation_space)
    with th.no_grad():
        latent = F.layer_norm(copied(processed["img"]), (8,))
    th.testing.assert_close(target(observations), th.cat([latent, observations["vec"]], dim=1))
    assert not target(observations).requires_grad


def test_copy_follows_the_online_encoder_and_the_representation_trains_the_encoder():
    model = _model(encoder_tau=0.5).learn(110)
    online = model.representation.psi.features_extractor.extractors["img"]
    copied = model.policy.diffusion_target.encoders["img"]
    before = _copy(copied)
    model.train(gradient_steps=1, batch_size=16)
    for old, new, current in zip(before, copied.parameters(), online.parameters(), strict=True):
        th.testing.assert_close(new, 0.5 * old + 0.5 * current.detach())
    losses = model.representation_learner.losses(model.replay_buffer.sample(16))
    model.representation.optimizer.zero_grad()
    losses["loss"].backward()
    assert all(param.grad is not None for param in online.parameters())


@pytest.mark.parametrize("share", [False, True])
def test_dict_image_model_trains_saves_and_loads(tmp_path, share):
    model = _model(policy_kwargs=dict(share_features_extractor=share)).learn(150)
    assert np.isfinite(model.logger.name_to_value["train/score_loss"])
    batch = {key: value[None] for key, value in ImageVectorEnv().reset(seed=3)[0].items()}
    expected, _ = model.predict(batch, deterministic=True)
    model.save(tmp_path / "model.zip")
    loaded = DiffRepSAC.load(tmp_path / "model.zip", env=ImageVectorEnv())
    np.testing.assert_array_equal(loaded.predict(batch, deterministic=True)[0], expected)
    copies = (model.policy.diffusion_target.encoders["img"], loaded.policy.diffusion_target.encoders["img"])
    assert all(th.equal(a, b) for a, b in zip(*(copy.parameters() for copy in copies), strict=True))
    loaded.learn(30, reset_num_timesteps=False)


def test_her_with_image_observations(tmp_path):
    her = dict(replay_buffer_class=HerReplayBuffer, replay_buffer_kwargs=dict(n_sampled_goal=2))
    model = _model(ImageGoalEnv(), **her)
    target = model.policy.diffusion_target
    assert target.keys == ["observation"] and target.image_keys == ["observation"] and target.output_dim == 8
    model.learn(150)
    data = model.replay_buffer.sample(16, env=None)
    assert target(data.next_observations).shape == (16, 8)
    assert_her_round_trip(model, ImageGoalEnv, tmp_path)
