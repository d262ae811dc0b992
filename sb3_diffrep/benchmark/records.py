"""
A run's records on disk, and their readers: ``seed<k>.csv`` (one row per evaluation, written by
:class:`EvalRecorder`), ``seed<k>.json`` (:class:`RunRecord`: the run's identity, the commit and versions of every
session, finished or not), ``seed<k>.done`` (the run finished: it reached its budget) or ``seed<k>.stopped`` (a
callback stopped it short of its budget); :func:`load_results` reads every finished run of a results folder into one
table, :func:`stopped_runs` lists those stopped early.
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import platform
import resource
import subprocess
import time
from collections.abc import Iterator
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import VecEnv, sync_envs_normalization

from sb3_diffrep.checkpoint.archive import write_atomically

if TYPE_CHECKING:
    import pandas as pd

#: The columns of a run's CSV.
CSV_FIELDS = "step eval_return_mean eval_return_std wall_time_s env_steps_per_s peak_memory_mb eval_success_rate".split()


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
    :param csv_path: The CSV (rewritten from the rows so far when training starts, then one row appended per evaluation)
    :param final_step: The run's last env step, always evaluated
    :param state: A :meth:`state_dict` to continue from (a resumed run; ``None``: a new run)
    """

    def __init__(
        self, eval_env: VecEnv, eval_freq: int, n_episodes: int, csv_path: Path, final_step: int, state: dict | None = None
    ) -> None:
        super().__init__()
        self.eval_env, self.eval_freq, self.n_episodes = eval_env, eval_freq, n_episodes
        self.csv_path, self.final_step = csv_path, final_step
        state = state or {"rows": [], "train_time": 0.0, "wall_time": 0.0}
        self.rows: list[list[Any]] = [list(row) for row in state["rows"]]
        self.train_time: float = state["train_time"]
        self._last = time.perf_counter()
        self._start = self._last - state["wall_time"]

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

    def _write(self, mode: str, rows: list[list[Any]]) -> None:
        with self.csv_path.open(mode, newline="") as handle:
            csv.writer(handle).writerows(rows)

    def _on_training_start(self) -> None:
        self.csv_path.parent.mkdir(parents=True, exist_ok=True)
        self._write("w", [CSV_FIELDS, *self.rows])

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
        self._write("a", [row])
        return True


_PACKAGES = ("sb3-diffrep", "stable-baselines3", "sb3-contrib", "rl_zoo3", "gymnasium", "mujoco", "torch", "numpy")


def git_commit() -> dict[str, Any]:
    """:return: ``{"commit": HEAD of the checkout the package runs from or None, "dirty": tracked files modified}``"""

    def git(*args: str) -> str:
        folder = Path(__file__).resolve().parent
        return subprocess.run(["git", *args], cwd=folder, capture_output=True, text=True, check=True, timeout=30).stdout

    try:
        return {"commit": git("rev-parse", "HEAD").strip(), "dirty": bool(git("status", "--porcelain", "-uno").strip())}
    except (OSError, subprocess.SubprocessError):  # not a git checkout (an installed wheel)
        return {"commit": None, "dirty": None}


def versions() -> dict[str, str | None]:
    """:return: Python's version and those of the packages a result depends on (``None``: not installed)"""
    found: dict[str, str | None] = {"python": platform.python_version()}
    for name in _PACKAGES:
        try:
            found[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            found[name] = None
    return found


def machine() -> dict[str, Any]:
    """
    The hardware a session ran on. Two machines with the same code, versions and seed may still differ in the last bits
    of a float (their CPUs run other kernels), and an RL run grows such a difference into another run; the same code on
    the same kind of CPU repeats a run bit for bit.

    :return: ``{"cpu": the CPU's model name (or None), "cpu_capability": the instruction set torch's kernels use
        (e.g. "AVX2"), "cores": logical cores, "platform": the OS and architecture}``
    """
    cpu = platform.processor() or None
    with contextlib.suppress(OSError):  # Linux names the model in /proc/cpuinfo; platform.processor() is often empty
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    capability = th.backends.cpu.get_cpu_capability()
    return {"cpu": cpu, "cpu_capability": capability, "cores": os.cpu_count(), "platform": platform.platform()}


def read_record(path: Path) -> dict[str, Any]:
    """
    :param path: A run's ``seed<k>.json``
    :return: Its content
    :raises ValueError: If it is not a UTF-8 JSON object (the message names the file)
    """
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as error:
        raise ValueError(f"{path}: unreadable ({error})") from error
    if not isinstance(record, dict):
        raise ValueError(f"{path}: unreadable (a JSON {type(record).__name__}, not an object)")
    return record


def write_record(path: Path, record: dict[str, Any]) -> None:
    """Write a ``seed<k>.json`` whole (a temporary file renamed over it): a reader never sees half a file."""
    text = json.dumps(record, indent=2, sort_keys=True) + "\n"
    write_atomically(path, lambda handle: handle.write(text.encode("utf-8")))


class RunRecord:
    """
    A run's ``seed<k>.json``: its identity (:meth:`~sb3_diffrep.benchmark.spec.RunSpec.record`) and its sessions.
    Every start appends one (its step, commit, dirty flag, torch threads, versions, :func:`machine`), so a run resumed on
    other code or another machine says so; :meth:`end` marks it finished or stopped early.

    :param path: The JSON file
    :param record: The run's identity
    :param sessions: The sessions so far as the run's checkpoint saved them, used when the JSON is gone (an unfinished
        run's JSON is not committed, its checkpoint is kept); the JSON's own list wins when it exists
    """

    def __init__(self, path: Path, record: dict[str, Any], sessions: list[dict[str, Any]] | None = None) -> None:
        self.path = path
        previous = read_record(path) if path.exists() else {"sessions": list(sessions or [])}
        self.data: dict[str, Any] = {**record, "sessions": previous.get("sessions", []), "finished": False}

    def start(self, step: int) -> None:
        """Record a session starting at env step ``step`` (0, or the checkpoint it resumes from)."""
        session = {"from_step": step, **git_commit(), "torch_threads": th.get_num_threads(), "versions": versions()}
        session["machine"] = machine()
        self.data["sessions"].append(session)
        self.data["commit"] = session["commit"]
        write_record(self.path, self.data)

    def end(self, step: int, budget: int) -> None:
        """
        Mark the run finished where it reached its budget (``seed<k>.done``, then the JSON), else ended at env step
        ``step``, short of it (a callback stopped it): not finished, ``stopped_early_at`` (the JSON, then ``seed<k>.stopped``).
        """
        if step >= budget:
            self.path.with_suffix(".done").touch()
        else:
            self.data["stopped_early_at"] = step
        self.data["finished"] = step >= budget
        write_record(self.path, self.data)
        if step < budget:
            self.path.with_suffix(".stopped").touch()


def seed_order(path: Path) -> tuple[int, str]:
    """:return: Sort key of a run's file (``seed<k>.csv``, ...): seeds in numeric order"""
    digits = path.name.split(".")[0].removeprefix("seed")
    return (int(digits), path.name) if digits.isdigit() else (-1, path.name)


def stopped_runs(out: Path, env_id: str) -> list[dict[str, Any]]:
    """
    :param out: Results folder
    :param env_id: Gymnasium id
    :return: The ``seed<k>.json`` of every run of the env that a callback stopped short of its budget
        (``seed<k>.stopped``), in folder and seed order, each with its ``folder`` (``<label>@<digest8>``)
    """
    env_folder = out / "runs" / env_id
    marks = sorted(env_folder.glob("*/seed*.stopped"), key=lambda path: (path.parent.name, seed_order(path)))
    return [{**read_record(mark.with_suffix(".json")), "folder": mark.parent.name} for mark in marks]


def load_results(out: Path, env_ids: list[str] | None = None) -> pd.DataFrame:
    """
    Every finished run under ``<out>/runs/`` as one table (pandas), one row per evaluation.

    :param out: Results folder
    :param env_ids: Only these envs (default: all)
    :return: The CSV columns (:data:`CSV_FIELDS`) and ``env``, ``label``, ``digest``, ``folder``
        (``<label>@<digest8>``), ``seed``; rows in env, folder, seed and step order
    """
    import pandas as pd  # the [zoo] extra (the benchmark's plots need it too)

    frames = []
    marks = (out / "runs").glob("*/*/seed*.done")
    for mark in sorted(marks, key=lambda mark: (mark.parent.parent.name, mark.parent.name, seed_order(mark))):
        env_id, folder, csv_path = mark.parent.parent.name, mark.parent.name, mark.with_suffix(".csv")
        if (env_ids is None or env_id in env_ids) and csv_path.exists():
            label, _, digest = folder.partition("@")  # a folder of 0.2's layout: its label, no digest
            seed = int(mark.stem.removeprefix("seed"))
            frames.append(pd.read_csv(csv_path).assign(env=env_id, label=label, digest=digest, folder=folder, seed=seed))
    columns = [*CSV_FIELDS, "env", "label", "digest", "folder", "seed"]
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=columns)
