"""One benchmark run: a label's algorithm on an env with a seed, trained under the protocol, evaluations to a CSV."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import VecEnv

from sb3_diffrep.benchmark.config import ZooEntry, merge_kwargs, task_entry
from sb3_diffrep.benchmark.envs import make_run_envs
from sb3_diffrep.benchmark.profiles import Label
from sb3_diffrep.benchmark.recorder import CSV_FIELDS, EvalRecorder


def build_run(
    label: Label, env_id: str, seed: int, steps: int, overrides: dict[str, Any] | None = None
) -> tuple[OffPolicyAlgorithm, VecEnv, ZooEntry]:
    """
    The model and the evaluation env of a run: the label's entry with the task definition of the shipped entry
    (:func:`~sb3_diffrep.benchmark.config.task_entry`), preprocessed as the zoo does (:class:`ZooEntry`), then the
    label's and the caller's overrides. Short budgets: the warm-up (``learning_starts``) is capped at a quarter of
    the run and the buffer at the run's length, for every algorithm alike.

    :param label: What to train
    :param env_id: Gymnasium id
    :param seed: Seed of training (the evaluation env uses ``seed + 10_000``)
    :param steps: Env steps
    :param overrides: Constructor arguments over the label's
    :return: ``(model, eval_env, entry)``
    """
    entry = ZooEntry(label.algo, env_id, task_entry(label.raw_entry(env_id), env_id), n_timesteps=steps)
    env, eval_env = make_run_envs(entry, seed)
    kwargs = merge_kwargs(merge_kwargs(entry.model_kwargs(env), label.overrides), overrides or {})
    kwargs["learning_starts"] = min(kwargs.get("learning_starts", 100), max(steps // 4, 1))
    kwargs["buffer_size"] = min(kwargs.get("buffer_size", 1_000_000), steps)
    model = label.algorithm_class(entry.policy, env, seed=seed, **kwargs)
    return model, eval_env, entry


def run_one(
    algo: str | Label,
    env_id: str,
    seed: int,
    steps: int,
    eval_freq: int,
    eval_episodes: int,
    csv_path: Path,
    overrides: dict[str, Any] | None = None,
) -> None:
    """
    Train one (label, env, seed) and write its evaluation CSV; ``<csv>.done`` marks completion.

    :param algo: An algorithm name (its own YAML entry) or a :class:`~sb3_diffrep.benchmark.profiles.Label`
    :param env_id: Gymnasium id
    :param seed: Seed of training (the evaluation env uses ``seed + 10_000``)
    :param steps: Env steps
    :param eval_freq: Env steps between evaluations
    :param eval_episodes: Deterministic episodes per evaluation
    :param csv_path: Output CSV
    :param overrides: Constructor arguments replacing the entry's (see :func:`~sb3_diffrep.benchmark.config.merge_kwargs`)
    """
    label = algo if isinstance(algo, Label) else Label(algo)
    model, eval_env, entry = build_run(label, env_id, seed, steps, overrides)
    csv_path.parent.mkdir(parents=True, exist_ok=True)
    with csv_path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(CSV_FIELDS)
        recorder = EvalRecorder(eval_env, eval_freq, eval_episodes, writer, handle, final_step=steps)
        model.learn(steps, callback=[recorder, *entry.callbacks])
    csv_path.with_suffix(".done").touch()
