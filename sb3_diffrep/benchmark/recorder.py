"""The evaluation record of a run: a callback that evaluates and writes one CSV row per evaluation, and its reader."""

from __future__ import annotations

import contextlib
import csv
import resource
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import VecEnv, sync_envs_normalization

from sb3_diffrep.benchmark.runinfo import seed_order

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
    length is not a multiple of ``eval_freq``), one CSV row each; none past the last step (where an on-policy
    algorithm completes its last rollout). Under ``VecNormalize`` the evaluation env's
    statistics are synced from the training env before each evaluation (as SB3's ``EvalCallback`` does). The success
    rate is that of the ``is_success`` info at episode ends (NaN for envs that report none).

    ``wall_time_s`` is the wall-clock time since the run started, ``env_steps_per_s`` the env steps per second of
    training time (evaluations and checkpoint writes excluded). A resumed run continues both from its checkpoint
    (:meth:`state_dict`), so the time between that checkpoint and the interruption is not counted.

    :param eval_env: The evaluation env
    :param eval_freq: Env steps between evaluations
    :param n_episodes: Episodes per evaluation
    :param csv_path: The CSV (rewritten from the rows so far when training starts, then one row per evaluation)
    :param final_step: The run's last env step, always evaluated
    :param state: A :meth:`state_dict` to continue from (a resumed run)
    """

    def __init__(
        self,
        eval_env: VecEnv,
        eval_freq: int,
        n_episodes: int,
        csv_path: Path,
        final_step: int,
        state: dict[str, Any] | None = None,
    ) -> None:
        super().__init__()
        self.eval_env, self.eval_freq, self.n_episodes = eval_env, eval_freq, n_episodes
        self.csv_path, self.final_step = csv_path, final_step
        state = state or {"rows": [], "train_time": 0.0, "wall_time": 0.0}
        self.rows: list[list[Any]] = [list(row) for row in state["rows"]]
        self.train_time: float = state["train_time"]
        self._last = time.perf_counter()
        self._start = self._last - state["wall_time"]
        self._handle: Any = None
        self._writer: Any = None

    def state_dict(self) -> dict[str, Any]:
        """:return: The rows so far and the time counters (call while :meth:`paused`)"""
        return {"rows": [list(row) for row in self.rows], "train_time": self.train_time, "wall_time": self._now()}

    def _now(self) -> float:
        return time.perf_counter() - self._start

    @contextlib.contextmanager
    def paused(self) -> Iterator[None]:
        """Time spent inside is not training time (evaluations, checkpoint writes)."""
        self.train_time += time.perf_counter() - self._last
        try:
            yield
        finally:
            self._last = time.perf_counter()

    def _on_training_start(self) -> None:
        self.csv_path.parent.mkdir(parents=True, exist_ok=True)
        self._handle = self.csv_path.open("w", newline="")
        self._writer = csv.writer(self._handle)
        self._writer.writerows([CSV_FIELDS, *self.rows])
        self._handle.flush()

    def close(self) -> None:
        """Close the CSV."""
        if self._handle is not None:
            self._handle.close()
            self._handle = None

    def _on_training_end(self) -> None:
        self.close()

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
        evaluated = self.rows[-1][0] if self.rows else None
        # An on-policy algorithm finishes its last rollout past the run's length: nothing is evaluated there.
        past_the_end = self.num_timesteps > self.final_step
        off_schedule = self.num_timesteps % self.eval_freq and self.num_timesteps != self.final_step
        if past_the_end or off_schedule or self.num_timesteps == evaluated:
            return True
        with self.paused():
            wall_time = self._now()
            returns, success_rate = self.evaluate()
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        row = [self.num_timesteps, float(np.mean(returns)), float(np.std(returns)), round(wall_time, 2)]
        row += [round(self.num_timesteps / max(self.train_time, 1e-9), 2), round(peak, 1), success_rate]
        self.rows.append(row)
        self._writer.writerow(row)
        self._handle.flush()
        return True


def load_runs(out: Path, env_id: str, algo: str) -> list[np.ndarray]:
    """:return: One structured array per finished seed of (env, algo), in seed order"""
    folder = out / "runs" / env_id / algo
    return [
        np.genfromtxt(path, delimiter=",", names=True, ndmin=1)
        for path in sorted(folder.glob("seed*.csv"), key=seed_order)
        if path.with_suffix(".done").exists()
    ]
