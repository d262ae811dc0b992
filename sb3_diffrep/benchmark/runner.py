"""
One run of a spec (:func:`run_one`): build, train, evaluate, records on disk, and mid-run checkpoints, so that a run
killed at any point continues from its last one and writes the evaluations of an uninterrupted run. A checkpoint at env
step ``t`` is ``step_<t>.ckpt`` (:func:`sb3_diffrep.checkpoint.save_checkpoint`: model, replay buffer, RNG states,
training env) and ``step_<t>.run.pkl`` (the evaluation env's state, the recorder's rows and clocks, the run's
sessions), the latter written first, both atomically: a checkpoint is complete once its ``.ckpt`` exists. It is taken
between two rollouts, after step ``t``'s gradient steps and evaluation, where ``learn(..., reset_num_timesteps=False)``
resumes; the two newest are kept. Not replayed: the state of callbacks from a YAML ``callback:`` and Ornstein-Uhlenbeck
action noise (SB3 resets action noise at every ``learn`` call).
"""

from __future__ import annotations

import pickle
import re
import shutil
import warnings
from pathlib import Path
from typing import Any

import cloudpickle
from filelock import FileLock, Timeout
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback

from sb3_diffrep.benchmark.records import EvalRecorder, RunRecord
from sb3_diffrep.benchmark.spec import RunSpec, prepare_run
from sb3_diffrep.checkpoint import capture_env_state, load_checkpoint, read_checkpoint, restore_env_state, save_checkpoint
from sb3_diffrep.checkpoint.archive import write_atomically

_CHECKPOINT = re.compile(r"step_(\d+)\.ckpt")


def _steps(folder: Path) -> list[int]:
    """:return: The steps of the checkpoints in ``folder``, newest first"""
    if not folder.is_dir():
        return []
    return sorted(
        (int(match.group(1)) for path in folder.iterdir() if (match := _CHECKPOINT.fullmatch(path.name))), reverse=True
    )


def save_run_checkpoint(
    folder: Path,
    model: BaseAlgorithm,
    recorder: EvalRecorder,
    keep_last: int = 2,
    sessions: list[dict[str, Any]] | None = None,
) -> Path:
    """
    Checkpoint a run (see the module docstring) and delete all but the ``keep_last`` newest checkpoints.

    :param folder: The run's checkpoint folder
    :param model: The model
    :param recorder: The run's recorder (its evaluation env and state are saved with the model)
    :param keep_last: Checkpoints kept
    :param sessions: The sessions of the run's ``seed<k>.json`` (:class:`~sb3_diffrep.benchmark.records.RunRecord`)
    :return: The ``.ckpt`` written
    """
    folder.mkdir(parents=True, exist_ok=True)
    step = model.num_timesteps
    eval_env_state = capture_env_state(recorder.eval_env)
    if not eval_env_state["captured"] or eval_env_state["skipped"]:
        warnings.warn(f"Evaluation env state not fully captured ({eval_env_state['skipped']}): resumed evaluations may differ")
    extras = {"recorder": recorder.state_dict(), "eval_env": eval_env_state, "sessions": list(sessions or [])}
    data = cloudpickle.dumps(extras)
    write_atomically(folder / f"step_{step}.run.pkl", lambda handle: handle.write(data))
    path = save_checkpoint(model, folder / f"step_{step}.ckpt")
    for old in _steps(folder)[keep_last:]:
        (folder / f"step_{old}.ckpt").unlink(missing_ok=True)
        (folder / f"step_{old}.run.pkl").unlink(missing_ok=True)
    return path


def latest_run_checkpoint(folder: Path) -> tuple[Path, dict[str, Any]] | None:
    """:return: The newest complete and intact checkpoint in ``folder``, if any: its ``.ckpt``, its ``.run.pkl``'s content"""
    for step in _steps(folder):
        path, extras_path = folder / f"step_{step}.ckpt", folder / f"step_{step}.run.pkl"
        try:
            read_checkpoint(path)
            extras = pickle.loads(extras_path.read_bytes())
        except (OSError, ValueError, EOFError, pickle.UnpicklingError):
            continue
        return path, extras
    return None


class RunCheckpointCallback(BaseCallback):
    """
    Write a run checkpoint (:func:`save_run_checkpoint`) every ``save_freq`` env steps, between two rollouts.

    :param folder: The run's checkpoint folder
    :param save_freq: Env steps between checkpoints
    :param recorder: The run's recorder
    :param sessions: The run's sessions (the list itself: sessions added later are saved too)
    """

    def __init__(self, folder: Path, save_freq: int, recorder: EvalRecorder, sessions: list[dict[str, Any]]) -> None:
        super().__init__()
        self.folder, self.save_freq, self.recorder, self.sessions = folder, save_freq, recorder, sessions
        self._periods = 0  # the checkpoint periods (save_freq env steps each) already past

    def _on_training_start(self) -> None:
        self._periods = self.num_timesteps // self.save_freq

    def _on_rollout_start(self) -> None:
        if self.num_timesteps // self.save_freq > self._periods:
            with self.recorder.paused():
                save_run_checkpoint(self.folder, self.model, self.recorder, sessions=self.sessions)
            self._periods = self.num_timesteps // self.save_freq

    def _on_step(self) -> bool:
        return True


class RunLockedError(RuntimeError):
    """Another process is running the same run (its lock is held)."""


class RunFinishedError(RunLockedError):
    """The run finished in another process after this command had listed it as to run."""


def run_one(spec: RunSpec) -> int:
    """
    Train one run and write its CSV and ``seed<k>.json``, ended by :meth:`~sb3_diffrep.benchmark.records.RunRecord.end`
    (``seed<k>.done`` at its budget; ``seed<k>.stopped`` where a callback, e.g. ``StopTrainingOnMaxEpisodes`` in the
    entry's ``callback``, stopped it before: the summary lists it apart, it is not run again). It resumes from its
    checkpoint folder (see the module docstring), checkpoints every ``spec.checkpoint_freq`` env steps (0: never) and
    deletes that folder when it ends; it holds a lock (``<checkpoint folder>.lock``, with ``filelock``; the OS releases
    it when the process dies) for as long as it runs.

    :param spec: The run
    :return: The env step it reached (``spec.steps`` or more if finished, fewer if stopped early)
    :raises RunLockedError: If another process is running it
    :raises RunFinishedError: If it finished in another process before this one could take the lock (its results are
        left as they are)
    :raises RuntimeError: If its settings here differ from those of its spec (the folder would not name them)
    """
    lock_path = spec.checkpoint_dir.with_suffix(".lock")
    lock_path.parent.mkdir(parents=True, exist_ok=True)
    try:
        lock = FileLock(lock_path, timeout=0)
        lock.acquire()
    except Timeout as error:
        raise RunLockedError(f"{spec}: being run by another process ({lock_path})") from error
    try:
        if spec.done or spec.stopped:
            raise RunFinishedError(f"{spec}: finished by another process")
        return _train(spec)
    finally:
        lock.release()


def _train(spec: RunSpec) -> int:
    prepared = prepare_run(spec.label, spec.env_id, spec.seed, spec.steps)
    try:  # the run's two envs are closed however it ends: one command runs many runs in one process
        if prepared.settings() != spec.settings:
            raise RuntimeError(f"{spec}: its settings here differ from its spec's (made by other code?)")
        saved = latest_run_checkpoint(spec.checkpoint_dir)
        path, extras = saved or (None, {})
        model = load_checkpoint(path, env=prepared.env, device=spec.device) if path else prepared.new_model(spec.device)
        if extras and extras["eval_env"]["captured"]:
            restore_env_state(prepared.eval_env, extras["eval_env"])
        if model.num_timesteps > spec.steps:
            raise ValueError(f"The checkpoint {path or ''} is at step {model.num_timesteps} > {spec.steps}")
        recorder = EvalRecorder(
            prepared.eval_env, spec.eval_freq, spec.eval_episodes, spec.csv_path, spec.steps, extras.get("recorder")
        )
        record = RunRecord(spec.csv_path.with_suffix(".json"), spec.record(), extras.get("sessions"))
        record.start(model.num_timesteps)
        callbacks = [recorder, *prepared.entry.callbacks]
        if spec.checkpoint_freq > 0:
            callbacks.append(
                RunCheckpointCallback(spec.checkpoint_dir, spec.checkpoint_freq, recorder, record.data["sessions"])
            )
        model.learn(spec.steps - model.num_timesteps, callback=callbacks, reset_num_timesteps=saved is None)
        record.end(model.num_timesteps, spec.steps)  # short of it where a callback returned False
        shutil.rmtree(spec.checkpoint_dir, ignore_errors=True)
        return model.num_timesteps
    finally:
        prepared.close()
