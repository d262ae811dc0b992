"""The benchmark reads zoo entries as the zoo does: policy, normalize, HER, wrappers, frame stacks, noise, schedules."""

import dataclasses
from typing import Any

import gymnasium as gym
import numpy as np
from rl_zoo3.utils import SimpleLinearSchedule
from stable_baselines3 import HerReplayBuffer
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.vec_env import VecFrameStack, VecNormalize

import sb3_diffrep.benchmark.records as recorder_module
from sb3_diffrep.benchmark import zoo_entry
from sb3_diffrep.benchmark.config import EpisodeEndCheck, ZooEntry
from sb3_diffrep.benchmark.profiles import Label
from sb3_diffrep.benchmark.runner import run_one
from sb3_diffrep.benchmark.spec import prepare_run
from tests.test_benchmark_resume import make_spec
from tests.helpers import TINY_POLICY_KWARGS

GOAL_ENV = "BenchmarkPointGoal-v0"
if GOAL_ENV not in gym.registry:
    gym.register(GOAL_ENV, entry_point="tests.goal_env:PointGoalEnv")


def shipped_fetch_reach_entry(env_id: str) -> dict[str, Any]:
    """DiffRepSAC's shipped FetchReach-v4 entry (MultiInputPolicy, normalize, HER), for the point-goal env."""
    return zoo_entry("diffrep_sac", "FetchReach-v4")


def zoo_fetch_reach_entry(env_id: str) -> dict[str, Any]:
    """rl_zoo3's SAC FetchReach entry, for the point-goal env."""
    return zoo_entry("sac", "FetchReach-v4")


def test_entry_lookup_falls_back_to_the_newest_earlier_version():
    fetch = zoo_entry("sac", "FetchReach-v4")  # the zoo ships FetchReach-v1 only
    assert fetch["policy"] == "MultiInputPolicy" and fetch["replay_buffer_class"] == "HerReplayBuffer"
    assert zoo_entry("sac", "Reacher-v5") == {"n_timesteps": 1e6, "policy": "MlpPolicy"}  # no Reacher key: default


def test_zoo_preprocessing_of_an_entry():
    entry = {
        "n_timesteps": 1000,
        "policy": "MlpPolicy",
        "learning_rate": "lin_7.3e-4",
        "train_freq": [1, "episode"],
        "noise_type": "normal",
        "noise_std": 0.3,
        "normalize": "dict(norm_obs=True, norm_reward=False)",
        "gamma": 0.98,
        "frame_stack": 2,
        "env_wrapper": [{"gymnasium.wrappers.TimeLimit": {"max_episode_steps": 50}}],
        "policy_kwargs": "dict(net_arch=[8])",
    }
    preprocessed = ZooEntry("sac", "Pendulum-v1", entry)
    env, eval_env = preprocessed.make_env(0), preprocessed.make_env(1, eval_env=True)
    kwargs = preprocessed.model_kwargs(env)
    assert isinstance(kwargs["learning_rate"], SimpleLinearSchedule) and kwargs["learning_rate"].initial_value == 7.3e-4
    assert kwargs["train_freq"] == (1, "episode") and kwargs["policy_kwargs"] == {"net_arch": [8]}
    assert isinstance(kwargs["action_noise"], NormalActionNoise) and "noise_type" not in kwargs
    assert {"normalize", "frame_stack", "env_wrapper", "n_timesteps"}.isdisjoint(kwargs)
    for venv, training in ((env, True), (eval_env, False)):
        assert isinstance(venv, VecFrameStack) and isinstance(venv.venv, VecNormalize)
        assert venv.venv.training is training and venv.venv.gamma == 0.98 and not venv.venv.norm_reward
        # The entry's wrapper, under the check that refuses an episode end the Monitor below it did not see
        assert isinstance(venv.envs[0], EpisodeEndCheck) and isinstance(venv.envs[0].env, gym.wrappers.TimeLimit)
        assert venv.envs[0].env._max_episode_steps == 50
    assert preprocessed.policy == "MlpPolicy"


def test_her_entry_with_normalize_evaluates_with_synced_statistics(tmp_path, monkeypatch):
    # Dict observations, MultiInputPolicy, HerReplayBuffer (a string in the YAML), VecNormalize on both envs
    checked = []

    def checked_evaluate_policy(model, env, *args, **kwargs):
        training_stats = model.get_vec_normalize_env().obs_rms
        assert isinstance(env, VecNormalize) and not env.training and not env.norm_reward
        for key, stats in env.obs_rms.items():  # the training env's statistics, copied just before
            assert stats is not training_stats[key] and stats.count == training_stats[key].count > 1
            np.testing.assert_array_equal(stats.mean, training_stats[key].mean)
            np.testing.assert_array_equal(stats.var, training_stats[key].var)
        checked.append(model.num_timesteps)
        return evaluate_policy(model, env, *args, **kwargs)

    evaluate_policy = recorder_module.evaluate_policy
    monkeypatch.setattr(recorder_module, "evaluate_policy", checked_evaluate_policy)
    tiny = dict(policy_kwargs=dict(TINY_POLICY_KWARGS), batch_size=32, n_noise_levels=100)
    labels = {
        "diffrep_sac": Label("diffrep_sac", entry=shipped_fetch_reach_entry, overrides=tiny),
        "sac": Label("sac", entry=zoo_fetch_reach_entry, overrides=dict(policy_kwargs=dict(net_arch=[16]), batch_size=32)),
    }
    for name, label in labels.items():
        checked.clear()
        spec = dataclasses.replace(make_spec(label, tmp_path, GOAL_ENV, steps=150), eval_freq=60, name=name)
        run_one(spec)
        table = np.genfromtxt(spec.csv_path, delimiter=",", names=True)
        assert checked == [60, 120, 150] and list(table["step"]) == checked
        assert np.all((table["eval_success_rate"] >= 0) & (table["eval_success_rate"] <= 1))
    model = prepare_run(labels["sac"], GOAL_ENV, 0, 150).new_model()
    assert isinstance(model.replay_buffer, HerReplayBuffer) and model.policy_class.__name__ == "MultiInputPolicy"
    assert isinstance(model.get_vec_normalize_env(), VecNormalize) and model.gamma == model.get_vec_normalize_env().gamma
    assert model.learning_starts == 150 // 4 and model.buffer_size == 150  # the short-budget caps
