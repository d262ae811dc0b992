"""The training and evaluation envs of a benchmark run."""

from __future__ import annotations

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
