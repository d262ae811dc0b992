"""The evaluation record of a run: a callback that evaluates and writes one CSV row per evaluation, and its reader."""

from __future__ import annotations

import resource
import time
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import VecEnv

CSV_FIELDS = ["step", "eval_return_mean", "eval_return_std", "wall_time_s", "env_steps_per_s", "peak_memory_mb"]


class EvalRecorder(BaseCallback):
    """
    Deterministic evaluation every ``eval_freq`` steps and at the last step of the run (once, also when the run
    length is not a multiple of ``eval_freq``), one CSV row each.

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

    def _on_step(self) -> bool:
        if self.num_timesteps % self.eval_freq == 0 or self.num_timesteps == self.final_step:
            now = time.perf_counter()
            self.train_time += now - self._last
            returns, _ = evaluate_policy(
                self.model, self.eval_env, self.n_episodes, deterministic=True, return_episode_rewards=True
            )
            peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
            row = [self.num_timesteps, float(np.mean(returns)), float(np.std(returns)), round(now - self._start, 2)]
            row += [round(self.num_timesteps / self.train_time, 2), round(peak, 1)]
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
