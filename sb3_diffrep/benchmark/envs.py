"""The training and evaluation envs of a benchmark run."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecFrameStack


def make_benchmark_env(env_id: str, env_kwargs: dict[str, Any], seed: int) -> VecEnv:
    """
    :param env_id: Gymnasium id
    :param env_kwargs: ``gym.make`` keyword arguments, plus ``frame_stack`` (``VecFrameStack``) if given
    :param seed: Seed of the env
    :return: A one-env ``VecEnv`` of the ``Monitor``-wrapped env
    """
    make_kwargs = {key: value for key, value in env_kwargs.items() if key != "frame_stack"}

    def make() -> gym.Env:
        return Monitor(gym.make(env_id, **make_kwargs))  # episode statistics for rollout/ep_* and evaluate_policy

    venv: VecEnv = DummyVecEnv([make])
    venv.seed(seed)
    if env_kwargs.get("frame_stack"):
        venv = VecFrameStack(venv, n_stack=env_kwargs["frame_stack"])
    return venv
