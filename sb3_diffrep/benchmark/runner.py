"""One benchmark run: an (algorithm, env, seed) trained under the protocol, its evaluations written to a CSV."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

from sb3_diffrep.benchmark.algorithms import ALGORITHMS
from sb3_diffrep.benchmark.config import constructor_kwargs, merge_kwargs, zoo_entry
from sb3_diffrep.benchmark.envs import make_benchmark_env
from sb3_diffrep.benchmark.recorder import CSV_FIELDS, EvalRecorder


def run_one(
    algo: str,
    env_id: str,
    seed: int,
    steps: int,
    eval_freq: int,
    eval_episodes: int,
    csv_path: Path,
    overrides: dict[str, Any] | None = None,
) -> None:
    """
    Train one (algorithm, env, seed) and write its evaluation CSV; ``<csv>.done`` marks completion.

    :param algo: Algorithm name
    :param env_id: Gymnasium id
    :param seed: Seed of training (the evaluation env uses ``seed + 10_000``)
    :param steps: Env steps
    :param eval_freq: Env steps between evaluations
    :param eval_episodes: Deterministic episodes per evaluation
    :param csv_path: Output CSV
    :param overrides: Constructor arguments replacing the YAML entry's (see :func:`merge_kwargs`)
    """
    kwargs, _ = constructor_kwargs(zoo_entry(algo, env_id))
    kwargs = merge_kwargs(kwargs, overrides or {})
    _, env_kwargs = constructor_kwargs(zoo_entry("diffrep_sac", env_id))  # one env definition for every algorithm
    # Short budgets: cap the warm-up at a quarter of the run, for every algorithm alike (no cap at the paper's 200K).
    kwargs["learning_starts"] = min(kwargs.get("learning_starts", 100), max(steps // 4, 1))
    kwargs["buffer_size"] = min(kwargs.get("buffer_size", 1_000_000), steps)
    env = make_benchmark_env(env_id, env_kwargs, seed)
    eval_env = make_benchmark_env(env_id, env_kwargs, seed + 10_000)
    model = ALGORITHMS[algo]("MlpPolicy", env, seed=seed, **kwargs)
    csv_path.parent.mkdir(parents=True, exist_ok=True)
    with csv_path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(CSV_FIELDS)
        model.learn(steps, callback=EvalRecorder(eval_env, eval_freq, eval_episodes, writer, handle, final_step=steps))
    csv_path.with_suffix(".done").touch()
