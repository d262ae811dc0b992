"""DiffRepCrossQ: CrossQ's critic design (joint BatchRenorm pass, no targets, delayed actor) on Diff-SR features."""

import copy
from collections import defaultdict

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.buffers import NStepReplayBuffer
from gymnasium import spaces
from sb3_contrib.common.torch_layers import BatchRenorm1d

from sb3_diffrep import DiffRepCrossQ, DiffRepSAC
from sb3_diffrep.benchmark import PROFILES
from sb3_diffrep.common.algorithm import StepInputs
from sb3_diffrep.registry import ALGORITHMS
from sb3_diffrep.benchmark.config import zoo_entry
from sb3_diffrep.benchmark.spec import prepare_run
from sb3_diffrep.checkpoint import ResumableCheckpointCallback, load_checkpoint
from sb3_diffrep.common.rff import PreNormRFFHead
from sb3_diffrep.diffrep_crossq import DiffRepCrossQPolicy
from sb3_diffrep.diffrep_crossq.policies import DEFAULT_NET_ARCH
from sb3_diffrep.zoo import main as zoo_main
from sb3_diffrep.zoo import shipped_config_path, with_default_config
from tests.helpers import flatten, tiny_kwargs

TINY_POLICY = dict(net_arch=dict(pi=[16], qf=[32]), psi_dim=8, psi_net_arch=[16], score_net_arch=[16], rff_dim=8)
TINY_POLICY["reward_net_arch"] = [16]


def tiny(**overrides):
    """DiffRepCrossQ keyword arguments with tiny networks; ``policy_kwargs`` entries are merged."""
    kwargs = dict(learning_starts=100, batch_size=32, n_noise_levels=100, seed=0, policy_kwargs=dict(TINY_POLICY))
    kwargs["policy_kwargs"].update(overrides.pop("policy_kwargs", {}))
    return {**kwargs, **overrides}


def _warm(**overrides) -> DiffRepCrossQ:
    """A model whose replay buffer holds the 100 warm-up transitions, before its first gradient step."""
    model = DiffRepCrossQ("MlpPolicy", "Pendulum-v1", **tiny(**overrides))
    model.learn(100)
    assert model._n_updates == 0 and model.replay_buffer.size() == 100
    return model


def _snapshot(model):
    return {name: value.detach().clone() for name, value in model.policy.state_dict().items()}


def _moved(before, model):
    return {name for name, value in model.policy.state_dict().items() if not th.equal(before[name], value)}


def _adam_steps(optimizer) -> int:
    steps = {int(state["step"]) for state in optimizer.state.values()}
    assert len(steps) <= 1
    return steps.pop() if steps else 0


def test_learns_with_crossq_defaults_and_logs():
    model = DiffRepCrossQ("MlpPolicy", "Pendulum-v1", **tiny())
    model.learn(300)
    assert model._n_updates == 200
    logged = model.logger.name_to_value
    for key in ("critic_loss", "actor_loss", "ent_coef", "ent_coef_loss", "score_loss", "reward_loss", "psi_norm"):
        assert np.isfinite(logged[f"train/{key}"]), key
    # CrossQ's defaults
    default = DiffRepCrossQ("MlpPolicy", "Pendulum-v1")
    assert default.learning_rate == 1e-3 and default.policy_delay == 3 and default.representation_lr == 3e-4
    assert default.actor.optimizer.defaults["betas"] == (0.5, 0.999) == default.critic.optimizer.defaults["betas"]
    assert default.representation.optimizer.defaults["betas"] == (0.9, 0.999)
    heads = default.critic.q_networks
    assert len(heads) == 2 and all(isinstance(head, PreNormRFFHead) for head in heads)
    assert [m.out_features for m in heads[0].modules() if isinstance(m, th.nn.Linear)][1:] == [1024, 1024, 1]
    assert default.policy.psi_dim == 256 and default.policy.score_model == "energy" and not default.policy.psi_batch_norm
    # CrossQ's placement: a BatchRenorm1d before every linear layer after the RFF layer
    layers = [type(m) for m in heads[0].modules() if isinstance(m, th.nn.Linear | BatchRenorm1d)][1:]
    assert layers == [BatchRenorm1d, th.nn.Linear] * 3


def test_save_load_gives_identical_actions_and_q_values(tmp_path):
    model = DiffRepCrossQ("MlpPolicy", "Pendulum-v1", **tiny(policy_kwargs=dict(psi_batch_norm=True)))
    model.learn(250)
    model.save(tmp_path / "model.zip")
    loaded = DiffRepCrossQ.load(tmp_path / "model.zip", env=model.get_env())
    observations = np.stack([model.observation_space.sample() for _ in range(16)])
    np.testing.assert_array_equal(
        loaded.predict(observations, deterministic=True)[0], model.predict(observations, deterministic=True)[0]
    )
    obs, _ = model.policy.obs_to_tensor(observations)
    actions = th.as_tensor(np.stack([model.action_space.sample() for _ in range(16)]))
    for algo in (model, loaded):
        algo.policy.set_training_mode(False)
    for ours, theirs in zip(model.critic(obs, actions), loaded.critic(obs, actions), strict=True):
        assert th.equal(ours, theirs)
    assert (
        flatten(model.representation.optimizer.state_dict()).keys()
        == flatten(loaded.representation.optimizer.state_dict()).keys()
    )
    for key, value in flatten(model.representation.optimizer.state_dict()).items():
        other = flatten(loaded.representation.optimizer.state_dict())[key]
        assert th.equal(value, other) if isinstance(value, th.Tensor) else value == other, key
    assert loaded.policy.psi_batch_norm and type(loaded.critic.psi_renorm) is BatchRenorm1d
    loaded.learn(50, reset_num_timesteps=False)


def test_joint_forward_normalises_with_both_halves():
    model = _warm()
    replay_data = model.replay_buffer.sample(32)
    head = model.critic.q_networks[0]
    layer = head.hidden[0]
    assert isinstance(layer, BatchRenorm1d)
    with th.no_grad():  # the (s, a) rows, before the step moves the RFF frequencies
        current_rows = head.rff(model.critic.psi(replay_data.observations, replay_data.actions))
    inputs = []
    layer.register_forward_pre_hook(lambda module, args: inputs.append((module.training, args[0].detach().clone())))
    old_mean = layer.ra_mean.clone()
    model._critic_step(replay_data, th.ones(1), defaultdict(list), 0)
    assert [(training, x.shape[0]) for training, x in inputs] == [(True, 64)]  # one pass over [(s, a); (s′, a′)]
    joint = inputs[0][1]
    assert th.allclose(joint[:32], current_rows)
    expected = old_mean + layer.momentum * (joint.mean(0) - old_mean)
    current_only = old_mean + layer.momentum * (current_rows.mean(0) - old_mean)
    assert th.allclose(layer.ra_mean, expected) and not th.allclose(layer.ra_mean, current_only)
    assert not any(m.training for m in model.critic.modules() if isinstance(m, BatchRenorm1d))  # eval mode after


def test_no_target_networks():
    model = DiffRepCrossQ("MlpPolicy", "Pendulum-v1", **tiny())
    assert not hasattr(model, "critic_target") and not hasattr(model.policy, "critic_target")
    assert not hasattr(model.policy, "psi_target")
    assert not [name for name in model.policy.state_dict() if "target" in name]
    assert model.critic.psi is model.representation.psi  # ψ is online, and not a parameter of the critic
    assert not {id(p) for p in model.representation.psi.parameters()} & {id(p) for p in model.critic.parameters()}


def test_representation_step_moves_only_the_representation():
    model = _warm()
    before = _snapshot(model)
    model._representation_step(32, defaultdict(list), 0)
    moved = _moved(before, model)
    assert moved and all(name.startswith("representation.") for name in moved)
    assert any(name.startswith("representation.psi.") for name in moved)
    assert any(name.startswith("representation.score_head.") for name in moved)
    assert any(name.startswith("representation.reward_head.") for name in moved)


@pytest.mark.parametrize("critic_trains_psi", [False, True])
def test_critic_step_moves_psi_only_with_critic_trains_psi(critic_trains_psi):
    model = _warm(critic_trains_psi=critic_trains_psi)
    before = _snapshot(model)
    model._critic_step(model.replay_buffer.sample(32), th.ones(1), defaultdict(list), 0)
    moved = _moved(before, model)
    assert any(name.startswith("critic.q_networks.") for name in moved)
    assert not any(name.startswith("actor.") for name in moved)
    assert not any(name.startswith(("representation.score_head.", "representation.reward_head.")) for name in moved)
    assert any(name.startswith("representation.psi.") for name in moved) == critic_trains_psi


def test_actor_and_temperature_update_every_policy_delay_steps():
    model = _warm(policy_delay=3, representation_updates=2)
    model.train(gradient_steps=7, batch_size=32)
    assert model._n_updates == 7
    assert _adam_steps(model.critic.optimizer) == 7 and _adam_steps(model.representation.optimizer) == 14
    assert _adam_steps(model.actor.optimizer) == 2 and _adam_steps(model.ent_coef_optimizer) == 2
    model.train(gradient_steps=2, batch_size=32)  # counted over the run: step 9 updates the actor
    assert _adam_steps(model.actor.optimizer) == 3


def test_actor_step_trains_the_actor_only_and_reads_the_critic_in_eval_mode():
    model = _warm()
    before = _snapshot(model)
    model._actor_step(model.replay_buffer.sample(32).observations, StepInputs(th.ones(1)), defaultdict(list), 0)
    moved = _moved(before, model)
    assert moved and all(name.startswith("actor.") for name in moved)  # the actor's BatchRenorm statistics included
    assert all(p.grad is None for p in [*model.critic.parameters(), *model.representation.parameters()])


@pytest.mark.parametrize("algorithm", [DiffRepCrossQ, DiffRepSAC])
def test_pretraining_runs_once_before_the_first_update_and_not_after_load(tmp_path, algorithm):
    if algorithm is DiffRepCrossQ:
        model = _warm(representation_pretrain_steps=5, representation_updates=1)
    else:
        model = DiffRepSAC(
            "MlpPolicy", "Pendulum-v1", seed=0, **tiny_kwargs(representation_pretrain_steps=5, representation_updates=1)
        )
        model.learn(100)
    critic_before = copy.deepcopy(model.critic.state_dict())
    model.train(gradient_steps=1, batch_size=32)
    assert _adam_steps(model.representation.optimizer) == 6 and _adam_steps(model.critic.optimizer) == 1
    assert "train/pretrain_score_loss" in model.logger.name_to_value
    assert any(not th.equal(value, model.critic.state_dict()[key]) for key, value in critic_before.items())
    model.train(gradient_steps=1, batch_size=32)
    assert _adam_steps(model.representation.optimizer) == 7
    model.save(tmp_path / "model.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    loaded = algorithm.load(tmp_path / "model.zip", env=model.get_env())
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    assert loaded.representation_pretrain_steps == 5
    loaded.learning_starts = 0
    loaded.learn(3, reset_num_timesteps=True)  # a new learn() call with a fresh step counter: still no pre-training
    assert loaded._n_updates == 5 and _adam_steps(loaded.representation.optimizer) == 7 + 3


def test_checkpoint_resume_is_bit_identical(tmp_path):
    model = DiffRepCrossQ("MlpPolicy", "Pendulum-v1", **tiny(representation_pretrain_steps=3))
    model.learn(250, callback=ResumableCheckpointCallback(150, tmp_path, keep_last=None))
    resumed = load_checkpoint(tmp_path / "checkpoint_150_steps.ckpt", env="Pendulum-v1")
    assert type(resumed) is DiffRepCrossQ and resumed.num_timesteps == 150
    resumed.learn(100, reset_num_timesteps=False)
    assert resumed._n_updates == model._n_updates == 150
    ours, theirs = flatten(model.get_parameters()), flatten(resumed.get_parameters())
    assert ours.keys() == theirs.keys() and any("representation.optimizer" in key for key in ours)
    for key, value in ours.items():
        assert th.equal(value, theirs[key]) if isinstance(value, th.Tensor) else value == theirs[key], key


class _SpaceEnv(gym.Env):
    """An env with the given observation and action spaces (for the space checks only)."""

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space) -> None:
        self.observation_space, self.action_space = observation_space, action_space

    def reset(self, *, seed=None, options=None):
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, False, False, {}


class _OtherNStepBuffer(NStepReplayBuffer):
    """A user's n-step buffer: its samples carry no one-step transitions for the score model."""


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        (dict(psi_target_mode="ema"), ValueError, "psi_target_mode='ema'"),
        (dict(policy_kwargs=dict(psi_target_mode="ema_next")), ValueError, "psi_target_mode='ema_next'"),
        (dict(tau=0.005), ValueError, "tau=0.005.*no target networks"),
        (dict(target_update_interval=2), ValueError, "target_update_interval"),
        (dict(psi_tau=0.01), ValueError, "psi_tau"),
        (dict(variant="neurips2024"), ValueError, "variant"),
        (dict(ucb_coef=0.1), ValueError, "ucb_coef"),
        (dict(critic_loss_coef=1.0), ValueError, "critic_loss_coef"),
        (dict(policy_delay=0), ValueError, "policy_delay"),
        (dict(representation_pretrain_steps=-1), ValueError, "representation_pretrain_steps"),
        (dict(representation_updates=-1), ValueError, "representation_updates"),
        (dict(critic_trains_psi="yes"), ValueError, "critic_trains_psi"),
        (dict(policy_kwargs=dict(batch_norm=False)), ValueError, "batch_norm"),
        (dict(policy_kwargs=dict(psi_batch_norm=1)), ValueError, "psi_batch_norm"),
        (dict(policy_kwargs=dict(share_features_extractor=True)), ValueError, "share_features_extractor"),
        (dict(policy_kwargs=dict(critic_net_arch=[0])), ValueError, "critic_net_arch"),
        (dict(n_steps=3, replay_buffer_class=_OtherNStepBuffer), ValueError, "cannot read one-step transitions"),
        (dict(no_such_argument=1), TypeError, "no_such_argument"),
    ],
)
def test_bad_arguments_name_the_parameter(kwargs, error, match):
    with pytest.raises(error, match=match):
        DiffRepCrossQ("MlpPolicy", "Pendulum-v1", **tiny(**kwargs))


def test_a_subclass_declares_the_settings_it_refuses():
    # DiffRepCrossQ reads its refusals from unsupported_settings, the class attribute every algorithm declares.
    class NoRewardHeadCrossQ(DiffRepCrossQ):
        unsupported_settings = {**DiffRepCrossQ.unsupported_settings, "reward_coef": (0.0, "no reward head here")}

    assert NoRewardHeadCrossQ("MlpPolicy", "Pendulum-v1", **tiny(reward_coef=0.0)).reward_coef == 0.0
    with pytest.raises(ValueError, match=r"does not support reward_coef=0\.1 \(only reward_coef=0\.0 is accepted\)"):
        NoRewardHeadCrossQ("MlpPolicy", "Pendulum-v1", **tiny(reward_coef=0.1))
    with pytest.raises(ValueError, match=r"tau=0\.005.*no target networks"):
        NoRewardHeadCrossQ("MlpPolicy", "Pendulum-v1", **tiny(tau=0.005))


def test_accepted_values_of_fixed_settings():
    model = DiffRepCrossQ("MlpPolicy", "Pendulum-v1", psi_target_mode="online", ucb_coef=0.0, **tiny())
    assert not hasattr(model, "psi_target_mode")


@pytest.mark.parametrize(
    "policy, env, match",
    [
        ("CnnPolicy", "Pendulum-v1", "policy='MlpPolicy' only.*CnnPolicy"),
        ("MlpPolicy", "CartPole-v1", "Box"),
        (
            DiffRepCrossQPolicy,
            _SpaceEnv(spaces.Dict({"a": spaces.Box(-1, 1, (2,))}), spaces.Box(-1, 1, (1,))),
            "Dict observation space",
        ),
        (DiffRepCrossQPolicy, _SpaceEnv(spaces.Box(0, 255, (32, 32, 3), np.uint8), spaces.Box(-1, 1, (1,))), "image"),
    ],
)
def test_unsupported_policies_and_spaces(policy, env, match):
    with pytest.raises(ValueError, match=match):
        DiffRepCrossQ(policy, env, **tiny())


def test_discrete_observations_are_supported():
    env = _SpaceEnv(spaces.Discrete(5), spaces.Box(-1, 1, (1,)))
    model = DiffRepCrossQ("MlpPolicy", env, **tiny(learning_starts=50))
    model.learn(80)
    assert model._n_updates == 30


def test_zoo_train_and_enjoy(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert with_default_config(["--algo", "diffrep_crossq"])[-1] == str(shipped_config_path("diffrep_crossq"))
    params = [
        "-params",
        "learning_starts:50",
        "batch_size:32",
        "n_noise_levels:100",
        "policy_kwargs:dict(net_arch=[16],psi_dim=8,psi_net_arch=[16],score_net_arch=[16],rff_dim=8,reward_net_arch=[16])",
    ]
    zoo_main(["train", "--algo", "diffrep_crossq", "--env", "Pendulum-v1", "-f", "logs", "--seed", "0", "-n", "120", *params])
    run = tmp_path / "logs" / "diffrep_crossq" / "Pendulum-v1_1"
    model = DiffRepCrossQ.load(run / "Pendulum-v1.zip")
    assert model.policy_delay == 2 and model.num_timesteps == 120  # policy_delay from the shipped YAML
    assert model.policy.critic_net_arch == [16] and model.policy.psi_dim == 8
    zoo_main(["enjoy", "--algo", "diffrep_crossq", "--env", "Pendulum-v1", "-f", "logs", "--no-render", "-n", "20"])


def test_shipped_yaml_entries():
    for env_id in ("Pendulum-v1", "HalfCheetah-v5", "Hopper-v5", "Walker2d-v5", "Ant-v5"):
        entry = zoo_entry("diffrep_crossq", env_id)
        assert entry["policy"] == "MlpPolicy" and entry["policy_delay"] == (2 if env_id == "Pendulum-v1" else 3)
    assert zoo_entry("diffrep_crossq", "Ant-v5")["env_kwargs"] == zoo_entry("diffrep_sac", "Ant-v5")["env_kwargs"]
    assert (
        zoo_entry("diffrep_crossq", "HalfCheetah-v5")["learning_starts"]
        == zoo_entry("crossq", "HalfCheetah-v5")["learning_starts"]
    )


def test_benchmark_entry_and_standard_label():
    assert ALGORITHMS["diffrep_crossq"] is DiffRepCrossQ
    profile = PROFILES["standard"]
    label = profile.labels["diffrep_crossq"]
    assert label.algorithm_class is DiffRepCrossQ
    assert all(profile.budget("diffrep_crossq", env) == profile.budget("crossq", env) == 20_000 for env in profile.envs)
    for name in ("diffrep_crossq", "crossq"):  # the same critic width: CrossQ's default 1024
        prepared = prepare_run(profile.labels[name], "Hopper-v5", 0, 20_000)
        assert "net_arch" not in prepared.kwargs.get("policy_kwargs", {}) and prepared.kwargs["policy_delay"] == 3
    prepared = prepare_run(label, "Hopper-v5", 0, 20_000)
    model = DiffRepCrossQ("MlpPolicy", prepared.env, **prepared.kwargs)
    assert [m.out_features for m in model.critic.q_networks[0].modules() if isinstance(m, th.nn.Linear)][1:] == [1024, 1024, 1]
    # #15's variants: the same critic, ψ pre-trained; and the one at CrossQ's arithmetic (32 RFF features, interval 3).
    for name, rff_dim, interval in (("diffrep_crossq_pretrain5k", None, 1), ("diffrep_crossq_pretrain5k_rff32_int3", 32, 3)):
        assert profile.budget(name, "Ant-v5") == 20_000
        kwargs = prepare_run(profile.labels[name], "Hopper-v5", 0, 20_000).kwargs
        assert kwargs["representation_pretrain_steps"] == 5000 and kwargs.get("representation_interval", 1) == interval
        # the class-default widths named explicitly, as the runs on record have them
        assert kwargs["policy_kwargs"]["net_arch"] == DEFAULT_NET_ARCH and kwargs["policy_kwargs"].get("rff_dim") == rff_dim


class _NanRewardWrapper(gym.Wrapper):
    def step(self, action):
        obs, _, terminated, truncated, info = self.env.step(action)
        return obs, float("nan"), terminated, truncated, info


def test_non_finite_reward_is_refused_before_it_is_stored():
    model = DiffRepCrossQ("MlpPolicy", _NanRewardWrapper(gym.make("Pendulum-v1")), **tiny())
    with pytest.raises(ValueError, match=r"Non-finite reward from the environment at env step 1"):
        model.learn(10)
    assert model.replay_buffer.size() == 0


def test_load_with_an_env_id(tmp_path):
    model = DiffRepCrossQ("MlpPolicy", "Pendulum-v1", **tiny())
    model.save(tmp_path / "model.zip")
    loaded = DiffRepCrossQ.load(tmp_path / "model.zip", env="Pendulum-v1")
    assert loaded.get_env() is not None and type(loaded.policy) is DiffRepCrossQPolicy


def test_zoo_optimize_is_refused_without_a_sampler(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit, match="no hyperparameter sampler for --algo diffrep_crossq"):
        zoo_main(["train", "--algo", "diffrep_crossq", "--env", "Pendulum-v1", "-optimize"])


def test_predict_and_rollouts_leave_the_batch_renorm_statistics_alone():
    model = _warm()
    model.train(gradient_steps=3, batch_size=32)
    before = _snapshot(model)
    model.predict(np.stack([model.observation_space.sample() for _ in range(8)]), deterministic=True)
    model.gradient_steps = 0  # collect with the policy, no training
    model.learn(20, reset_num_timesteps=False)
    assert not _moved(before, model)
