"""Throughput mode: env steps/s of the algorithms side by side in one process."""

from __future__ import annotations

import time
from typing import Any

import torch as th

from sb3_diffrep.registry import ALGORITHMS


def throughput(
    algos: list[str],
    envs: list[str],
    steps: int,
    warmup: int,
    rounds: int,
    diffrep_kwargs: dict[str, Any],
    compare: dict[str, dict[str, Any]] | None = None,
) -> str:
    """
    Env steps/s of each algorithm (SB3 defaults, one gradient step per env step) in one process: after ``warmup``
    steps, ``steps`` timed steps split into ``rounds`` rounds that alternate between the algorithms (and the
    DiffRepSAC configurations of ``compare``).

    :param algos: Algorithm names
    :param envs: Gymnasium ids
    :param steps: Timed env steps per algorithm
    :param warmup: Untimed env steps first
    :param rounds: Alternating rounds
    :param diffrep_kwargs: DiffRepSAC arguments
    :param compare: More DiffRepSAC configurations, label → arguments, timed in the same rounds
    :return: A markdown table per env
    """
    # label → (class, constructor arguments)
    configs = {name: (ALGORITHMS[name], diffrep_kwargs if name == "diffrep_sac" else {}) for name in algos}
    for label, kwargs in (compare or {}).items():
        if label in configs:
            raise ValueError(f"--compare label {label!r} is already an algorithm of the run: choose another")
        configs[label] = (ALGORITHMS["diffrep_sac"], kwargs)
    lines = [f"torch {th.__version__}, {th.get_num_threads()} threads"]
    for env_id in envs:
        models = {}
        for name, (algorithm, kwargs) in configs.items():
            models[name] = algorithm("MlpPolicy", env_id, learning_starts=100, seed=0, **kwargs)
            models[name].learn(warmup)
        elapsed = dict.fromkeys(models, 0.0)
        per_round = max(steps // rounds, 1)
        for _ in range(rounds):
            for name, model in models.items():
                start = time.perf_counter()
                model.learn(per_round, reset_num_timesteps=False)
                elapsed[name] += time.perf_counter() - start
        speeds = {name: per_round * rounds / elapsed[name] for name in models}
        lines += ["", f"{env_id}: {per_round * rounds} timed env steps each, {rounds} alternating rounds", ""]
        lines += ["| algorithm | env steps/s | ratio to SAC |", "|---|---|---|"]
        for name, speed in speeds.items():
            ratio = f"{speed / speeds['sac']:.2f}" if "sac" in speeds else "–"
            lines.append(f"| {name} | {speed:.1f} | {ratio} |")
    return "\n".join(lines)
