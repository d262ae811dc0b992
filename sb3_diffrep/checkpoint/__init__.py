"""
Exact-resume checkpoints for SB3 algorithms (DiffRepSAC, DiffRepCrossQ and SB3's or sb3-contrib's own).

``model.save`` + ``save_replay_buffer`` (SB3's answer to preemption) lose the random-number states and the
environment's position, so a resumed run is not the run that would have happened. A checkpoint here holds:

* the model zip (every network and optimizer, ``num_timesteps``, ``_n_updates``, ``_last_obs``, the episode-info
  buffers and the progress counters, as ``model.save`` writes them);
* the replay buffer;
* the random-number states: Python's ``random``, NumPy's global generator, torch (and CUDA when present), and the
  generators of the model's observation and action spaces;
* the environment's state, where it can be captured (:mod:`sb3_diffrep.checkpoint.env_state`): for a ``DummyVecEnv``
  every wrapper layer's Python attributes (episode step counters, Monitor statistics, the env's ``np_random``, ...)
  and, for MuJoCo envs, the full integration state (``mj_getState``); ``VecNormalize`` statistics.

What cannot be captured: envs living in other processes (``SubprocVecEnv``) and attributes that do not pickle
(e.g. Box2D worlds, renderers). Those are reported in the manifest (``env_captured``/``skipped``) and by a warning
on save; resuming such a run starts new episodes, so checkpoint at episode ends
(``ResumableCheckpointCallback(..., at_episode_end=True)``) to lose nothing.

The archive (:mod:`sb3_diffrep.checkpoint.archive`) is written atomically and every member carries a SHA-256 in the
manifest, checked on load, so a truncated or half-written file never loads as a valid checkpoint.

Checkpoints are taken between two rollouts (after the previous gradient steps), which is where a resumed
``learn(..., reset_num_timesteps=False)`` picks up. gSDE noise resampling at rollout start is not replayed.
"""

from sb3_diffrep.checkpoint.archive import CHECKPOINT_FORMAT, MANIFEST, MEMBERS, read_checkpoint
from sb3_diffrep.checkpoint.callbacks import ResumableCheckpointCallback
from sb3_diffrep.checkpoint.env_state import capture_env_state, restore_env_state
from sb3_diffrep.checkpoint.resume import load_checkpoint, save_checkpoint

__all__ = [
    "CHECKPOINT_FORMAT",
    "MANIFEST",
    "MEMBERS",
    "ResumableCheckpointCallback",
    "capture_env_state",
    "load_checkpoint",
    "read_checkpoint",
    "restore_env_state",
    "save_checkpoint",
]
