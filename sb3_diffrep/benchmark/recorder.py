"""The evaluation record of a run: a callback that evaluates and writes one CSV row per evaluation, and its reader."""

from __future__ import annotations

import resource
import time
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import VecEnv, sync_envs_normalization

CSV_FIELDS = [
    "step",
    "eval_return_mean",
    "eval_return_std",
    "wall_time_s",
    "env_steps_per_s",
    "peak_memory_mb",
    "eval_success_rate",
]


class EvalRecorder(BaseCallback):
    """
    Deterministic evaluation every ``eval_freq`` steps and at the last step of the run (once, also when the run
    length is not a multiple of ``eval_freq``), one CSV row each. Under ``VecNormalize`` the evaluation env's
    statistics are synced from the training env before each evaluation (as SB3's ``EvalCallback`` does). The success
    rate is that of the ``is_success`` info at episode ends (NaN for envs that report none).

    :param eval_env: The evaluation env
    :param eval_freq: Env steps between evaluations
    :param n_episodes: Episodes per evaluation
    :param writer: A ``csv.writer``
    :param handle: The file it writes to (flushed after each row)
    :param final_step: The run's last env step (``model.learn(final_step)``), always evaluated
    """

    def __init__(self, eval_env: VecEnv, eval_freq: int, n_episodes: int, writer: Any, handle: Any, final_step: int) -> None:
        super().__init__()
        self.eval_env, self.eval_freq, self.n_episodes = eval_env, eval_freq, n_episodes
        self.writer, self.handle = writer, handle
        self.final_step = final_step
        self.train_time = 0.0
        self._last = time.perf_counter()
        self._start = self._last

    def evaluate(self) -> tuple[list[float], float]:
        """:return: The episode returns and the success rate of one deterministic evaluation"""
        if self.model.get_vec_normalize_env() is not None:
            sync_envs_normalization(self.training_env, self.eval_env)
        successes: list[bool] = []

        def record_success(locals_: dict[str, Any], _globals: dict[str, Any]) -> None:
            if locals_["done"] and locals_["info"].get("is_success") is not None:
                successes.append(bool(locals_["info"]["is_success"]))

        returns, _ = evaluate_policy(
            self.model,
            self.eval_env,
            self.n_episodes,
            deterministic=True,
            return_episode_rewards=True,
            callback=record_success,
        )
        return list(returns), float(np.mean(successes)) if successes else float("nan")  # type: ignore[arg-type]

    def _on_step(self) -> bool:
        if self.num_timesteps % self.eval_freq == 0 or self.num_timesteps == self.final_step:
            now = time.perf_counter()
            self.train_time += now - self._last
            returns, success_rate = self.evaluate()
            peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
            row = [self.num_timesteps, float(np.mean(returns)), float(np.std(returns)), round(now - self._start, 2)]
            row += [round(self.num_timesteps / self.train_time, 2), round(peak, 1), success_rate]
            self.writer.writerow(row)
            self.handle.flush()
            self._last = time.perf_counter()
        return True


def load_runs(out: Path, env_id: str, algo: str) -> list[np.ndarray]:
    """:return: One structured array per finished seed of (env, algo)"""
    folder = out / "runs" / env_id / algo
    return [
        np.genfromtxt(path, delimiter=",", names=True, ndmin=1)
        for path in sorted(folder.glob("seed*.csv"))
        if path.with_suffix(".done").exists()
    ]
