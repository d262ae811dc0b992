"""The training and evaluation envs of a benchmark run."""

from __future__ import annotations

from typing import Any

from stable_baselines3.common.vec_env import VecEnv

from sb3_diffrep.benchmark.config import ZooEntry

#: The evaluation env's seed is the training seed plus this.
EVAL_SEED_OFFSET = 10_000


def make_run_envs(entry: ZooEntry, seed: int) -> tuple[VecEnv, VecEnv]:
    """
    :param entry: The run's preprocessed entry
    :param seed: Seed of the run
    :return: ``(training env, evaluation env)``, both made by the zoo's ``create_envs``; the evaluation env is seeded
        ``seed + 10_000`` and, under ``normalize``, wraps a ``VecNormalize`` that neither updates its statistics nor
        normalizes rewards (its statistics are synced from the training env before each evaluation)
    """
    return entry.make_env(seed), entry.make_env(seed + EVAL_SEED_OFFSET, eval_env=True)


def make_benchmark_env(env_id: str, env_kwargs: dict[str, Any], seed: int) -> VecEnv:
    """
    :param env_id: Gymnasium id
    :param env_kwargs: ``gym.make`` keyword arguments, plus ``frame_stack`` (``VecFrameStack``) if given
    :param seed: Seed of the env
    :return: A one-env ``VecEnv`` of the ``Monitor``-wrapped env (made by the zoo's ``create_envs``)
    """
    entry: dict[str, Any] = {"env_kwargs": {key: value for key, value in env_kwargs.items() if key != "frame_stack"}}
    if env_kwargs.get("frame_stack"):
        entry["frame_stack"] = env_kwargs["frame_stack"]
    return ZooEntry("benchmark", env_id, entry).make_env(seed)
