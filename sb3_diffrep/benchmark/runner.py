"""One benchmark run: a label's algorithm on an env with a seed, trained under the protocol, evaluations to a CSV."""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import VecEnv

from sb3_diffrep.benchmark.config import ZooEntry, merge_kwargs, task_entry
from sb3_diffrep.benchmark.envs import EVAL_SEED_OFFSET, make_run_envs
from sb3_diffrep.benchmark.profiles import Label
from sb3_diffrep.benchmark.recorder import EvalRecorder
from sb3_diffrep.benchmark.resume import RunCheckpointCallback, latest_run_checkpoint
from sb3_diffrep.benchmark.runinfo import (
    RunInfo,
    describe_differences,
    describe_settings,
    recorded_differences,
    settings_with_steps,
)


class RunLockedError(RuntimeError):
    """Another process is running the same run (same CSV)."""


class RunFinishedError(RunLockedError):
    """The run finished (its ``<csv>.done`` exists) in another process after this command had listed it as to run."""


class RecordedSettingsError(ValueError):
    """Runs in the results folder were made with other settings than their label's now (see :func:`run_settings`)."""


@dataclasses.dataclass
class PreparedRun:
    """The envs and the constructor arguments of a run, before its model exists."""

    label: Label
    entry: ZooEntry
    env: VecEnv
    eval_env: VecEnv
    kwargs: dict[str, Any]
    seed: int

    def new_model(self, device: str = "auto") -> BaseAlgorithm:
        """
        :param device: The torch device of the model (not a setting of the run: it is not recorded)
        :return: The model, built and seeded
        """
        return self.label.algorithm_class(self.entry.policy, self.env, seed=self.seed, **{**self.kwargs, "device": device})

    def settings(self) -> dict[str, Any]:
        """:return: The effective settings, for the run's JSON"""
        return {
            "policy": self.entry.policy if isinstance(self.entry.policy, str) else self.entry.policy.__qualname__,
            **self.kwargs,
            "env_kwargs": self.entry.env_kwargs,
            "frame_stack": self.entry.frame_stack,
            "normalize": self.entry.normalize_kwargs if self.entry.normalize else False,
        }


def prepare_run(label: Label, env_id: str, seed: int, steps: int, overrides: dict[str, Any] | None = None) -> PreparedRun:
    """
    The label's entry with the task definition of the shipped entry (:func:`~sb3_diffrep.benchmark.config.task_entry`),
    preprocessed as the zoo does (:class:`~sb3_diffrep.benchmark.config.ZooEntry`); the label's dropped
    arguments and ``policy_kwargs`` keys, then the label's and the caller's overrides. Short budgets: the warm-up
    (``learning_starts``) is capped at a quarter of the run and the buffer at the run's length, for every off-policy
    algorithm alike (an on-policy one, RecurrentPPO, takes its entry as it is).

    :param label: What to train
    :param env_id: Gymnasium id
    :param seed: Seed of training (the evaluation env uses ``seed + 10_000``)
    :param steps: Env steps
    :param overrides: Constructor arguments over the label's
    :return: The prepared run
    """
    entry = ZooEntry(label.algo, env_id, task_entry(label.raw_entry(env_id), env_id, label.task), n_timesteps=steps)
    env, eval_env = make_run_envs(entry, seed)
    kwargs = {key: value for key, value in entry.model_kwargs(env).items() if key not in label.drop_keys}
    if label.drop_policy_kwargs and kwargs.get("policy_kwargs"):
        kwargs["policy_kwargs"] = {k: v for k, v in kwargs["policy_kwargs"].items() if k not in label.drop_policy_kwargs}
    kwargs = merge_kwargs(merge_kwargs(kwargs, label.overrides), overrides or {})
    if issubclass(label.algorithm_class, OffPolicyAlgorithm):
        kwargs["learning_starts"] = min(kwargs.get("learning_starts", 100), max(steps // 4, 1))
        kwargs["buffer_size"] = min(kwargs.get("buffer_size", 1_000_000), steps)
    return PreparedRun(label, entry, env, eval_env, kwargs, seed)


def run_settings(label: Label, env_id: str, seed: int, steps: int, overrides: dict[str, Any] | None = None) -> dict[str, str]:
    """
    :param label: What the run trains
    :param env_id: Gymnasium id
    :param seed: Seed of training
    :param steps: Env steps
    :param overrides: Constructor arguments over the label's
    :return: The effective settings of the run (see :func:`prepare_run`) as its ``seed<k>.json`` records them (the
        run's envs are made to read them, and closed)
    """
    prepared = prepare_run(label, env_id, seed, steps, overrides)
    try:
        return describe_settings(prepared.settings())
    finally:
        prepared.env.close()
        prepared.eval_env.close()


def run_lock_path(csv_path: Path, checkpoint_dir: Path | None) -> Path:
    """
    :return: The lock file a run holds: ``<checkpoint_dir>.lock`` (with the checkpoints, out of the results), else
        ``<csv>.lock``
    """
    return checkpoint_dir.with_suffix(".lock") if checkpoint_dir is not None else csv_path.with_suffix(".lock")


@contextlib.contextmanager
def run_lock(path: Path) -> Iterator[None]:
    """Hold an exclusive lock on the file ``path`` (released by the OS if the process dies)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as error:
            raise RunLockedError(f"{path}: the run is being run by another process") from error
        yield


def run_one(
    algo: str | Label,
    env_id: str,
    seed: int,
    steps: int,
    eval_freq: int,
    eval_episodes: int,
    csv_path: Path,
    overrides: dict[str, Any] | None = None,
    checkpoint_dir: Path | None = None,
    checkpoint_freq: int = 0,
    device: str = "auto",
) -> None:
    """
    Train one (label, env, seed) and write its evaluation CSV and ``seed<k>.json``; ``<csv>.done`` marks completion.
    With a ``checkpoint_dir``, a run that has a checkpoint there continues from it (:mod:`~sb3_diffrep.benchmark.resume`)
    and, with ``checkpoint_freq > 0``, checkpoints every ``checkpoint_freq`` env steps; the folder is deleted when the
    run finishes.

    :param algo: An algorithm name (its own YAML entry) or a :class:`~sb3_diffrep.benchmark.profiles.Label`
    :param env_id: Gymnasium id
    :param seed: Seed of training (the evaluation env uses ``seed + 10_000``)
    :param steps: Env steps
    :param eval_freq: Env steps between evaluations
    :param eval_episodes: Deterministic episodes per evaluation
    :param csv_path: Output CSV
    :param overrides: Constructor arguments replacing the entry's (see :func:`~sb3_diffrep.benchmark.config.merge_kwargs`)
    :param checkpoint_dir: The run's checkpoint folder
    :param checkpoint_freq: Env steps between checkpoints (0: none)
    :param device: The torch device of the model (``auto``, ``cpu``, ``cuda``; a resumed run may change it)
    :raises RunLockedError: If another process is running it (``<checkpoint_dir>.lock``, else ``<csv>.lock``, is locked)
    :raises RecordedSettingsError: If the run's ``seed<k>.json`` records other settings or steps (nothing is written)
    :raises RunFinishedError: If it finished in another process (``<csv>.done``) before this one could take the lock:
        its results are left as they are
    """
    label = algo if isinstance(algo, Label) else Label(algo)
    with run_lock(run_lock_path(csv_path, checkpoint_dir)):
        if csv_path.with_suffix(".done").exists():
            raise RunFinishedError(f"{csv_path}: finished by another process")
        prepared = prepare_run(label, env_id, seed, steps, overrides)
        description = _run_description(prepared, csv_path.parent.name, env_id, steps, eval_freq, eval_episodes)
        # Checked again under the lock: runs may have been moved here (--relabel) since the command started.
        differences = recorded_differences(csv_path.with_suffix(".json"), settings_with_steps(description["settings"], steps))
        if differences:
            prepared.env.close()
            prepared.eval_env.close()
            raise RecordedSettingsError(f"{csv_path.with_suffix('')}: {describe_differences(differences)}")
        saved = latest_run_checkpoint(checkpoint_dir) if checkpoint_dir is not None else None
        model = saved.restore(prepared.env, prepared.eval_env, device) if saved is not None else prepared.new_model(device)
        if model.num_timesteps > steps:
            raise ValueError(f"The checkpoint {saved.path if saved else ''} is at step {model.num_timesteps} > {steps} steps")
        recorder = EvalRecorder(
            prepared.eval_env, eval_freq, eval_episodes, csv_path, steps, state=saved.extras["recorder"] if saved else None
        )
        info = RunInfo(csv_path.with_suffix(".json"), description, sessions=saved.extras.get("sessions") if saved else None)
        info.start(model.num_timesteps)
        callbacks = [recorder, *prepared.entry.callbacks]
        if checkpoint_dir is not None and checkpoint_freq > 0:
            callbacks.append(RunCheckpointCallback(checkpoint_dir, checkpoint_freq, recorder, info.sessions))
        try:
            model.learn(steps - model.num_timesteps, callback=callbacks, reset_num_timesteps=saved is None)
        finally:
            recorder.close()
        csv_path.with_suffix(".done").touch()
        info.finish()
        if checkpoint_dir is not None:
            shutil.rmtree(checkpoint_dir, ignore_errors=True)


def _run_description(
    prepared: PreparedRun, name: str, env_id: str, steps: int, eval_freq: int, eval_episodes: int
) -> dict[str, Any]:
    algorithm = prepared.label.algorithm_class
    return {
        "label": name,
        "label_description": prepared.label.description,
        "algorithm": f"{algorithm.__module__}.{algorithm.__qualname__}",
        "env": env_id,
        "seed": prepared.seed,
        "eval_seed": prepared.seed + EVAL_SEED_OFFSET,
        "steps": steps,
        "eval_freq": eval_freq,
        "eval_episodes": eval_episodes,
        "settings": describe_settings(prepared.settings()),
    }
