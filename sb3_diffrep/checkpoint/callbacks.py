"""A callback writing exact-resume checkpoints during ``learn``."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from sb3_diffrep.checkpoint.resume import save_checkpoint


def _checkpoint_step(path: Path) -> int:
    try:
        return int(path.stem.rsplit("_", 2)[-2])
    except (IndexError, ValueError):
        return -1


class ResumableCheckpointCallback(BaseCallback):
    """
    Write an exact-resume checkpoint every ``save_freq`` env steps, keeping the last ``keep_last``.

    Checkpoints are taken at the start of a rollout (after the gradient steps of the previous one), where
    ``learn(..., reset_num_timesteps=False)`` resumes.

    :param save_freq: Env steps between checkpoints (counted over all envs)
    :param save_path: Folder of the checkpoints (``{name_prefix}_{num_timesteps}_steps.ckpt``)
    :param name_prefix: File-name prefix
    :param keep_last: How many checkpoints to keep (older ones are deleted); ``None`` keeps all
    :param at_episode_end: Only checkpoint when every env has just finished an episode (for envs whose state
        cannot be captured)
    :param verbose: 1 prints each checkpoint written
    """

    def __init__(
        self,
        save_freq: int,
        save_path: str | os.PathLike,
        name_prefix: str = "checkpoint",
        keep_last: int | None = 3,
        at_episode_end: bool = False,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        if isinstance(save_freq, bool) or not isinstance(save_freq, int) or save_freq < 1:
            raise ValueError(f"save_freq must be an int >= 1, got {save_freq!r}")
        if keep_last is not None and (isinstance(keep_last, bool) or not isinstance(keep_last, int) or keep_last < 1):
            raise ValueError(f"keep_last must be None or an int >= 1, got {keep_last!r}")
        self.save_freq = save_freq
        self.save_path = Path(save_path)
        self.name_prefix = name_prefix
        self.keep_last = keep_last
        self.at_episode_end = at_episode_end
        self._next_save: int | None = None

    def _on_training_start(self) -> None:
        self._next_save = (self.model.num_timesteps // self.save_freq + 1) * self.save_freq

    def _on_rollout_start(self) -> None:
        assert self._next_save is not None
        num_timesteps = self.model.num_timesteps
        if num_timesteps < self._next_save:
            return
        episode_starts = getattr(self.model, "_last_episode_starts", None)
        if self.at_episode_end and episode_starts is not None and not np.all(episode_starts):
            return
        path = save_checkpoint(self.model, self.save_path / f"{self.name_prefix}_{num_timesteps}_steps.ckpt")
        self._next_save = (num_timesteps // self.save_freq + 1) * self.save_freq
        if self.verbose >= 1:
            print(f"Saving checkpoint to {path}")
        if self.keep_last is not None:
            existing = sorted(self.save_path.glob(f"{self.name_prefix}_*_steps.ckpt"), key=_checkpoint_step)
            for old in existing[: -self.keep_last]:
                old.unlink()

    def _on_step(self) -> bool:
        return True
