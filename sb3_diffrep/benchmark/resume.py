"""
Mid-run checkpoints, so that a run killed at any point continues from its last one and writes the evaluations of an
uninterrupted run. A checkpoint at env step ``t`` is ``step_<t>.ckpt`` (:func:`sb3_diffrep.checkpoint.save_checkpoint`:
model, replay buffer, RNG states, training env) and ``step_<t>.run.pkl`` (the evaluation env's state, the recorder's
rows and clocks, the run's sessions), the latter written first, both atomically: a checkpoint is complete once its
``.ckpt`` exists. It is taken between two rollouts, after step ``t``'s gradient steps and evaluation, where
``learn(..., reset_num_timesteps=False)`` resumes; the two newest are kept. Not replayed: the state of callbacks from a
YAML ``callback:`` and Ornstein-Uhlenbeck action noise (SB3 resets action noise at every ``learn`` call).
"""

from __future__ import annotations

import dataclasses
import pickle
import re
import warnings
from pathlib import Path
from typing import Any

import cloudpickle
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.vec_env import VecEnv

from sb3_diffrep.benchmark.records import EvalRecorder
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


@dataclasses.dataclass
class RunCheckpoint:
    """A complete run checkpoint found on disk."""

    step: int
    path: Path
    extras: dict[str, Any]

    def restore(self, env: VecEnv, eval_env: VecEnv, device: str = "auto") -> BaseAlgorithm:
        """
        :param env: The run's training env, built anew
        :param eval_env: The run's evaluation env, built anew (its state is restored in place)
        :param device: The torch device to load the model on
        :return: The model, ready for ``learn(remaining, reset_num_timesteps=False)``
        """
        model = load_checkpoint(self.path, env=env, device=device)
        assert isinstance(model, BaseAlgorithm)
        if self.extras["eval_env"]["captured"]:
            restore_env_state(eval_env, self.extras["eval_env"])
        return model


def latest_run_checkpoint(folder: Path) -> RunCheckpoint | None:
    """:return: The newest complete and intact checkpoint in ``folder``, if any"""
    for step in _steps(folder):
        path, extras_path = folder / f"step_{step}.ckpt", folder / f"step_{step}.run.pkl"
        try:
            read_checkpoint(path)
            extras = pickle.loads(extras_path.read_bytes())
        except (OSError, ValueError, EOFError, pickle.UnpicklingError):
            continue
        return RunCheckpoint(step, path, extras)
    return None


class RunCheckpointCallback(BaseCallback):
    """
    Write a run checkpoint (:func:`save_run_checkpoint`) every ``save_freq`` env steps, between two rollouts.

    :param folder: The run's checkpoint folder
    :param save_freq: Env steps between checkpoints
    :param recorder: The run's recorder
    :param sessions: The run's sessions (the list itself: sessions added later are saved too)
    """

    def __init__(
        self, folder: Path, save_freq: int, recorder: EvalRecorder, sessions: list[dict[str, Any]] | None = None
    ) -> None:
        super().__init__()
        self.folder, self.save_freq, self.recorder = folder, save_freq, recorder
        self.sessions = sessions if sessions is not None else []
        self._next_save = save_freq

    def _on_training_start(self) -> None:
        self._next_save = (self.num_timesteps // self.save_freq + 1) * self.save_freq

    def _on_rollout_start(self) -> None:
        if self.num_timesteps < self._next_save:
            return
        with self.recorder.paused():
            assert isinstance(self.model, BaseAlgorithm)
            save_run_checkpoint(self.folder, self.model, self.recorder, sessions=self.sessions)
        self._next_save = (self.num_timesteps // self.save_freq + 1) * self.save_freq

    def _on_step(self) -> bool:
        return True
