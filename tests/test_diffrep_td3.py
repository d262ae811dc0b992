"""DiffRepTD3: TD3's actor, target policy smoothing and delayed updates on Diff-SR features."""

import inspect
import re

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import HerReplayBuffer
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import FakeImageEnv
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.vec_env import VecNormalize

from sb3_diffrep import DiffRepTD3
from sb3_diffrep.benchmark import PROFILES
from sb3_diffrep.benchmark.spec import prepare_run
from sb3_diffrep.common.diffusion_targets import DictStateTarget, LatentTarget
from sb3_diffrep.common.policies import DiffRepCritic
from sb3_diffrep.diffrep_td3 import DiffRepTD3Policy
from sb3_diffrep.registry import ALGORITHMS
from tests.goal_env import PointGoalEnv
from tests.helpers import assert_her_round_trip, flatten, tiny_kwargs


def _tiny(**overrides):
    """DiffRepTD3 keyword arguments with tiny networks (no ``representation_updates`` beyond DiffRepSAC's tiny ones)."""
    return tiny_kwargs(**overrides)


def _params(module: th.nn.Module) -> list[th.Tensor]:
    return [param.detach().clone() for param in module.parameters()]


def _same(before: list[th.Tensor], module: th.nn.Module) -> bool:
    return all(th.equal(a, b) for a, b in zip(before, module.parameters(), strict=True))


def test_trains_saves_and_loads_model_policy_and_buffer(tmp_path):
    noise = NormalActionNoise(np.zeros(1), 0.1 * np.ones(1))
    model = DiffRepTD3("MlpPolicy", "Pendulum-v1", seed=0, action_noise=noise, **_tiny())
    assert isinstance(model.critic, DiffRepCritic) and model.critic.psi is model.representation.psi
    assert model.critic_loss_coef == 1.0 and model.policy_delay == 2 and model.psi_target is None
    model.learn(200)
    logged = model.logger.name_to_value
    assert {"train/critic_loss", "train/actor_loss", "train/score_loss", "train/reward_loss"} <= set(logged)
    obs = model.get_env().reset()
    action, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "model.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    loaded = DiffRepTD3.load(tmp_path / "model.zip", env="Pendulum-v1")
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], action)
    saved, restored = flatten(model.get_parameters()), flatten(loaded.get_parameters())
    assert saved.keys() == restored.keys() and "representation.optimizer.state.0.exp_avg." in saved
    assert all(th.equal(saved[key], restored[key]) for key in saved if isinstance(saved[key], th.Tensor))
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    assert loaded.replay_buffer.size() == model.replay_buffer.size()
    loaded.learn(50, reset_num_timesteps=False)
    model.policy.save(tmp_path / "policy.zip")
    policy = DiffRepTD3Policy.load(tmp_path / "policy.zip")
    np.testing.assert_array_equal(policy.predict(obs, deterministic=True)[0], action)


def test_actor_and_targets_update_every_policy_delay_steps_counted_over_the_run():
    model = DiffRepTD3("MlpPolicy", "Pendulum-v1", seed=0, policy_delay=3, **_tiny())
    model.learn(120)  # 20 gradient steps
    calls = {"actor": [], "targets": 0}
    actor_step, update_targets = model._actor_step, model._update_targets
    model._actor_step = lambda obs, inputs, logs, step: calls["actor"].append(step) or actor_step(obs, inputs, logs, step)

    def counted_update() -> None:
        calls["targets"] += 1
        update_targets()

    model._update_targets = counted_update
    start = model._n_updates
    model.train(gradient_steps=7, batch_size=16)
    assert calls["actor"] == [step for step in range(start, start + 7) if (step + 1) % 3 == 0]
    assert calls["targets"] == len(calls["actor"])


def test_target_policy_smoothing_and_the_actor_update_through_frozen_psi():
    model = DiffRepTD3("MlpPolicy", "Pendulum-v1", seed=0, target_noise_clip=0.1, **_tiny())
    model.learn(150)
    batch = model.replay_buffer.sample(64)
    next_actions, log_prob = model._next_actions(batch, 0)
    assert log_prob is None and next_actions.abs().max() <= 1
    with th.no_grad():
        target_actions = model.actor_target(batch.next_observations)
    unclipped = (next_actions - target_actions)[target_actions.abs() < 0.9]
    assert 0 < unclipped.abs().max() <= 0.1 + 1e-6  # N(0, 0.2²) clipped at ±0.1
    psi, heads, actor = _params(model.representation.psi), _params(model.critic), _params(model.actor)
    logs = {"actor_loss": []}
    model._actor_step(batch.observations, None, logs, 0)
    assert _same(psi, model.representation.psi) and _same(heads, model.critic) and not _same(actor, model.actor)
    assert all(param.requires_grad for param in model.representation.psi.parameters())
    with th.no_grad():
        expected = -model.critic.q1_forward(batch.observations, model.actor(batch.observations)).mean()
    assert expected.item() != pytest.approx(logs["actor_loss"][0], abs=0)  # the actor moved


def test_spectral2025_variant_reads_the_polyak_copy_and_normalises_the_actor(tmp_path):
    model = DiffRepTD3(
        "MlpPolicy", "Pendulum-v1", variant="spectral2025", seed=0, learning_starts=50, batch_size=16, n_noise_levels=50,
        policy_kwargs=dict(net_arch=[16], psi_dim=8, psi_net_arch=[16], score_net_arch=[16], critic_net_arch=[16], rff_dim=8),
    )  # fmt: skip
    assert model.psi_target_mode == "ema" and model.critic.psi is model.psi_target is model.critic_target.psi
    assert any(isinstance(module, th.nn.LayerNorm) for module in model.actor.mu)
    assert model.critic_loss_coef == 1.0  # TD3's Σ_k MSE: the algorithm's convention, which no variant changes
    psi_target = _params(model.psi_target)
    model.learn(100)
    assert not _same(psi_target, model.psi_target)  # ψ̄ follows ψ (Polyak, psi_tau)
    model.save(tmp_path / "model.zip")
    loaded = DiffRepTD3.load(tmp_path / "model.zip")
    assert loaded.psi_target_mode == "ema" and loaded.policy.actor_layer_norm
    assert all(th.equal(a, b) for a, b in zip(model.psi_target.parameters(), loaded.psi_target.parameters(), strict=True))
    model.policy.save(tmp_path / "policy.zip")  # the policy alone rebuilds the LayerNorm actor from its parameters
    policy = DiffRepTD3Policy.load(tmp_path / "policy.zip")
    obs = np.zeros((1, 3), np.float32)
    np.testing.assert_array_equal(policy.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])


def test_multi_env_vec_normalize_and_seeding():
    def trained() -> DiffRepTD3:
        env = VecNormalize(make_vec_env("Pendulum-v1", n_envs=2, seed=0))
        return DiffRepTD3("MlpPolicy", env, seed=3, **_tiny(learning_starts=60)).learn(160)

    first, second = trained(), trained()
    assert first.num_timesteps == 160 and first._n_updates > 0
    assert all(th.equal(a, b) for a, b in zip(first.policy.parameters(), second.policy.parameters(), strict=True))


@pytest.mark.parametrize(
    "kwargs, error, message",
    [
        (dict(foo=1), TypeError, "DiffRepTD3.__init__.. got an unexpected keyword argument 'foo'"),
        (dict(temperature_loss="alpha"), ValueError, "TD3 has no temperature"),
        (dict(variant="neurips2024"), ValueError, "variant=None or 'spectral2025'"),
        (dict(representation_updates=-1), ValueError, "representation_updates must be an int >= 0"),
        (dict(policy_kwargs=dict(share_features_extractor=True)), ValueError, "share_features_extractor"),
        (dict(psi_target_mode="ema", critic_trains_psi=True), ValueError, "cannot be combined"),
    ],
)
def test_bad_input_names_the_problem(kwargs, error, message):
    with pytest.raises(error, match=message):
        DiffRepTD3("MlpPolicy", "Pendulum-v1", **kwargs)


def test_an_algorithm_declares_the_settings_it_refuses():
    # The extension point of TargetCriticAlgorithm (and DiffRepCrossQ): a setting with the only value accepted.
    class NoRewardHeadTD3(DiffRepTD3):
        unsupported_settings = {**DiffRepTD3.unsupported_settings, "reward_coef": (0.0, "no reward head here")}

    assert NoRewardHeadTD3("MlpPolicy", "Pendulum-v1", reward_coef=0.0, _init_setup_model=False).reward_coef == 0.0
    with pytest.raises(ValueError, match=r"NoRewardHeadTD3 does not support reward_coef=0\.1 \(only reward_coef=0\.0"):
        NoRewardHeadTD3("MlpPolicy", "Pendulum-v1", reward_coef=0.1)
    with pytest.raises(ValueError, match="TD3 has no temperature"):
        NoRewardHeadTD3("MlpPolicy", "Pendulum-v1", temperature_loss="alpha")
    DiffRepTD3("MlpPolicy", "Pendulum-v1", temperature_loss=None, _init_setup_model=False)  # None: the default


def test_td3_arguments_reach_td3_and_diffrep_settings_the_core(monkeypatch):
    # TD3's arguments (positional too) go to TD3, the Diff-SR ones to the core.
    kwargs = dict(policy_delay=3, representation_updates=2, ucb_coef=0.1, ucb_momentum=0.2)
    model = DiffRepTD3("MlpPolicy", "Pendulum-v1", 5e-4, 3000, 50, **kwargs, policy_kwargs=dict(psi_dim=32, n_critics=3))
    assert (model.learning_rate, model.buffer_size, model.learning_starts, model.policy_delay) == (5e-4, 3000, 50, 3)
    assert (model.representation_updates, model.ucb_momentum, model.critic_loss_coef) == (2, 0.2, 1.0)
    assert (model.policy.psi_dim, model.policy.n_critics, len(model.critic.q_networks)) == (32, 3, 3)
    made = []
    monkeypatch.setattr("sb3_diffrep.common.algorithm.maybe_make_env", lambda env, verbose: made.append(env))
    with pytest.raises(TypeError, match=r"DiffRepTD3\.__init__\(\) got an unexpected keyword argument 'polcy_delay'"):
        DiffRepTD3("MlpPolicy", "Pendulum-v1", polcy_delay=3)
    assert made == []  # refused before any env is made


def test_discrete_actions_are_refused():
    with pytest.raises(ValueError, match="DiffRepTD3 supports Box"):
        DiffRepTD3("MlpPolicy", "CartPole-v1")


def test_cnn_policy_diffuses_the_latent_of_the_encoder_copy(tmp_path):
    env = FakeImageEnv(action_dim=2, screen_height=40, screen_width=40, n_channels=1, discrete=False)
    kwargs = _tiny(policy_kwargs=dict(features_extractor_kwargs=dict(features_dim=32)))
    model = DiffRepTD3("CnnPolicy", env, buffer_size=300, seed=0, **kwargs)
    assert isinstance(model.policy.diffusion_target, LatentTarget) and model.policy.target_encoder is not None
    assert type(model.actor.features_extractor).__name__ == type(model.representation.psi.features_extractor).__name__
    assert model.actor.features_extractor is not model.representation.psi.features_extractor
    encoder_copy = _params(model.policy.target_encoder)
    model.learn(150)
    assert not _same(encoder_copy, model.policy.target_encoder)  # Polyak-updated with the other targets (encoder_tau)
    obs = model.get_env().reset()
    model.save(tmp_path / "cnn.zip")
    loaded = DiffRepTD3.load(tmp_path / "cnn.zip", env=env)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])


def test_multi_input_policy_with_her(tmp_path):
    her = dict(replay_buffer_class=HerReplayBuffer, replay_buffer_kwargs=dict(n_sampled_goal=4))
    model = DiffRepTD3("MultiInputPolicy", PointGoalEnv(), seed=0, **_tiny(**her))
    target = model.policy.diffusion_target
    assert isinstance(target, DictStateTarget) and target.keys == ["observation"]
    model.learn(150)
    assert_her_round_trip(model, PointGoalEnv, tmp_path)


def test_registry_and_benchmark_labels():
    assert ALGORITHMS["diffrep_td3"] is DiffRepTD3 and ALGORITHMS["td3"].__name__ == "TD3"
    profile = PROFILES["standard"]
    runs = {name: prepare_run(profile.labels[name], "Hopper-v5", 0, 20_000).kwargs for name in ("diffrep_td3", "td3")}
    for name, kwargs in runs.items():  # the same TD3 loop: warm-up, exploration noise, learning rate, batch
        assert all(profile.budget(name, env) == 20_000 for env in profile.envs)
        assert isinstance(kwargs["action_noise"], NormalActionNoise)
    for key in ("learning_starts", "batch_size", "gamma", "tau"):
        assert runs["diffrep_td3"].get(key) == runs["td3"].get(key), key
    assert runs["diffrep_td3"]["learning_rate"](1.0) == runs["td3"]["learning_rate"](1.0) == 1e-3
    prepared = prepare_run(profile.labels["diffrep_td3"], "Hopper-v5", 0, 20_000)
    model = DiffRepTD3("MlpPolicy", prepared.env, **prepared.kwargs)
    assert model.critic_trains_psi and model.policy.critic_net_arch == [256] and model.actor.net_arch == [400, 300]


def test_non_finite_reward_is_not_stored():
    class NanReward(gym.Wrapper):
        def step(self, action):
            obs, _, terminated, truncated, info = self.env.step(action)
            return obs, float("nan"), terminated, truncated, info

    model = DiffRepTD3("MlpPolicy", NanReward(gym.make("Pendulum-v1")), **_tiny())
    with pytest.raises(ValueError, match="Non-finite reward"):
        model.learn(5)


def test_diffrep_sac_and_td3_spell_out_the_core_defaults():
    # Both signatures repeat the defaults of the core's arguments (for their docs): they must not drift apart.
    from sb3_diffrep import DiffRepSAC
    from sb3_diffrep.common.target_critic import TARGET_CRITIC_DEFAULTS

    sac, td3 = inspect.signature(DiffRepSAC).parameters, inspect.signature(DiffRepTD3).parameters
    core = {"variant": None, **TARGET_CRITIC_DEFAULTS, "check_finite": True}
    assert all(sac[name].default == td3[name].default == default for name, default in core.items())


def test_the_constructor_is_spelled_out_in_td3s_form():
    # Issue #39: DiffRepTD3 has its own constructor (no signature synthesised from TD3's), in SB3's form: TD3's
    # arguments with TD3's defaults and positions, then the Diff-SR ones by keyword; one :param: line per argument.
    from stable_baselines3 import TD3

    from sb3_diffrep.common.settings import DiffRepKwargs

    td3 = list(inspect.signature(TD3).parameters.values())
    # TD3's arguments by position, policy_kwargs, verbose and _init_setup_model included (the synthesised signature
    # showed them so, but the constructor took them by keyword only: "got multiple values for argument").
    values = {p.name: p.default for p in td3[2:]} | dict(
        policy_kwargs=dict(psi_dim=8), policy_delay=3, _init_setup_model=False
    )
    model = DiffRepTD3("MlpPolicy", "Pendulum-v1", *values.values())
    assert model.policy_delay == 3 and model.policy_kwargs["psi_dim"] == 8 and not hasattr(model, "critic")
    with pytest.raises(TypeError, match="positional"):  # the Diff-SR arguments are keyword-only
        DiffRepTD3("MlpPolicy", "Pendulum-v1", *values.values(), None)
    parameters = list(inspect.signature(DiffRepTD3).parameters.values())
    assert [(p.name, p.kind, p.default) for p in parameters[: len(td3)]] == [(p.name, p.kind, p.default) for p in td3]
    core = ["variant", "encoder_tau", "ucb_regularization", "ucb_momentum", "ucb_update_interval", "check_finite"]
    assert [p.name for p in parameters[len(td3) :]] == [*core, "diffrep_kwargs"]
    assert all(p.kind is p.KEYWORD_ONLY for p in parameters[len(td3) : -1])
    assert parameters[-1].kind is inspect.Parameter.VAR_KEYWORD
    settings = [name for name in DiffRepKwargs.__annotations__ if name not in ("feature_updates", "temperature_loss")]
    assert re.findall(r":param (\w+):", DiffRepTD3.__doc__) == [p.name for p in parameters] + settings
    assert "__init__" in vars(DiffRepTD3) and "__signature__" not in vars(DiffRepTD3)  # what its file shows
