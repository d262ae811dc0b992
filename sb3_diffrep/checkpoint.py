"""
Exact-resume checkpoints for SB3 off-policy algorithms (DiffRepSAC and SB3's own).

``model.save`` + ``save_replay_buffer`` (SB3's answer to preemption) lose the random-number states and the
environment's position, so a resumed run is not the run that would have happened. A checkpoint here holds:

* the model zip (every network and optimizer, ``num_timesteps``, ``_n_updates``, ``_last_obs``, the episode-info
  buffers and the progress counters, as ``model.save`` writes them);
* the replay buffer;
* the random-number states: Python's ``random``, NumPy's global generator, torch (and CUDA when present), and the
  generators of the model's observation and action spaces;
* the environment's state, where it can be captured (see :func:`capture_env_state`): for a ``DummyVecEnv`` every
  wrapper layer's Python attributes (episode step counters, Monitor statistics, the env's ``np_random``, ...) and, for
  MuJoCo envs, the full integration state (``mj_getState``); ``VecNormalize`` statistics.

What cannot be captured: envs living in other processes (``SubprocVecEnv``) and attributes that do not pickle
(e.g. Box2D worlds, renderers). Those are reported in the manifest (``env_captured``/``skipped``) and by a warning
on save; resuming such a run starts new episodes, so checkpoint at episode ends
(``ResumableCheckpointCallback(..., at_episode_end=True)``) to lose nothing.

Writes are atomic: the archive is written to a temporary file in the target folder, flushed to disk and renamed
over the final name; every member carries a SHA-256 in the manifest, checked on load, so a truncated or
half-written file never loads as a valid checkpoint.

Checkpoints are taken between two rollouts (after the previous gradient steps), which is where a resumed
``learn(..., reset_num_timesteps=False)`` picks up. gSDE noise resampling at rollout start is not replayed.
"""

from __future__ import annotations

import hashlib
import importlib
import io
import json
import os
import pickle
import random
import tempfile
import warnings
import zipfile
from pathlib import Path
from typing import Any

import cloudpickle
import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm, maybe_make_env
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecEnvWrapper

CHECKPOINT_FORMAT = 1
MANIFEST = "manifest.json"
MEMBERS = ("model.zip", "replay_buffer.pkl", "state.pkl")
# Attributes of env layers that are references to other layers or rebuilt by the env itself.
_SKIPPED_ENV_ATTRIBUTES = {"env", "_env", "venv", "model", "data", "mujoco_renderer", "viewer", "_viewers", "renderer"}


def _is_picklable(value: Any) -> bool:
    try:
        pickle.dumps(value)
    except Exception:
        return False
    return True


def _layers(env: gym.Env) -> list[gym.Env]:
    layers = [env]
    while isinstance(layers[-1], gym.Wrapper):
        layers.append(layers[-1].env)
    return layers


def _capture_layer(layer: Any, skipped: list[str], where: str) -> dict[str, Any]:
    state: dict[str, Any] = {"class": type(layer).__qualname__, "attributes": {}}
    for name, value in vars(layer).items():
        if name in _SKIPPED_ENV_ATTRIBUTES or isinstance(value, gym.Env | VecEnv):
            continue
        if _is_picklable(value):
            state["attributes"][name] = value
        else:
            skipped.append(f"{where}.{name}")
    data = getattr(layer, "data", None)
    model = getattr(layer, "model", None)
    if data is not None and model is not None and type(data).__name__ == "MjData":
        import mujoco

        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        physics = np.empty(mujoco.mj_stateSize(model, spec))
        mujoco.mj_getState(model, data, physics, spec)
        state["mujoco_state"] = physics
    return state


def _restore_layer(layer: Any, state: dict[str, Any], where: str) -> None:
    if type(layer).__qualname__ != state["class"]:
        raise ValueError(f"Environment layer {where} is a {type(layer).__qualname__}, the checkpoint holds a {state['class']}")
    vars(layer).update(state["attributes"])
    if "mujoco_state" in state:
        import mujoco

        mujoco.mj_setState(layer.model, layer.data, state["mujoco_state"], mujoco.mjtState.mjSTATE_INTEGRATION)
        mujoco.mj_forward(layer.model, layer.data)


def capture_env_state(env: VecEnv | None) -> dict[str, Any]:
    """
    Capture what can be captured of a VecEnv's state (see the module docstring).

    :param env: The model's env
    :return: ``{"captured": bool, "skipped": [...], "wrappers": [...], "envs": [...] | None, "vec": {...}}``
    """
    result: dict[str, Any] = {"captured": False, "skipped": [], "wrappers": [], "envs": None, "vec": {}}
    if env is None:
        return result
    venv: Any = env
    while isinstance(venv, VecEnvWrapper):
        result["wrappers"].append(_capture_layer(venv, result["skipped"], type(venv).__name__))
        venv = venv.venv
    if not isinstance(venv, DummyVecEnv):
        result["skipped"].append(f"{type(venv).__name__} (environments in other processes)")
        return result
    result["vec"] = {
        name: getattr(venv, name) for name in ("_seeds", "_options", "buf_obs", "buf_dones", "buf_rews", "buf_infos")
    }
    result["envs"] = [
        [_capture_layer(layer, result["skipped"], f"envs[{i}].{type(layer).__name__}") for layer in _layers(sub_env)]
        for i, sub_env in enumerate(venv.envs)
    ]
    result["captured"] = True
    return result


def restore_env_state(env: VecEnv, state: dict[str, Any]) -> None:
    """
    Restore a state captured by :func:`capture_env_state` into an env of the same structure.

    :param env: The model's env (built anew)
    :param state: The captured state
    """
    venv: Any = env
    for i, wrapper_state in enumerate(state["wrappers"]):
        if not isinstance(venv, VecEnvWrapper):
            raise ValueError(f"The env has fewer VecEnv wrappers than the checkpoint ({len(state['wrappers'])})")
        _restore_layer(venv, wrapper_state, f"VecEnv wrapper {i}")
        venv = venv.venv
    if state["envs"] is None:
        return
    if not isinstance(venv, DummyVecEnv) or len(venv.envs) != len(state["envs"]):
        raise ValueError(f"The checkpoint holds {len(state['envs'])} envs in a DummyVecEnv; the env given is {env}")
    for name, value in state["vec"].items():
        setattr(venv, name, value)
    for i, (sub_env, layer_states) in enumerate(zip(venv.envs, state["envs"], strict=True)):
        layers = _layers(sub_env)
        if len(layers) != len(layer_states):
            chain = " > ".join(type(layer).__name__ for layer in layers)
            raise ValueError(f"envs[{i}] has wrappers {chain}; the checkpoint holds {len(layer_states)} layers")
        for layer, layer_state in zip(layers, layer_states, strict=True):
            _restore_layer(layer, layer_state, f"envs[{i}].{type(layer).__name__}")


def _rng_state(model: BaseAlgorithm) -> dict[str, Any]:
    return {
        "python": random.getstate(),
        "numpy": np.random.get_state(),
        "torch": th.get_rng_state(),
        "cuda": th.cuda.get_rng_state_all() if th.cuda.is_available() else None,
        "action_space": model.action_space.np_random.bit_generator.state,
        "observation_space": model.observation_space.np_random.bit_generator.state,
    }


def _set_rng_state(model: BaseAlgorithm, state: dict[str, Any]) -> None:
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    th.set_rng_state(state["torch"])
    if state["cuda"] is not None and th.cuda.is_available():
        th.cuda.set_rng_state_all(state["cuda"])
    model.action_space.np_random.bit_generator.state = state["action_space"]
    model.observation_space.np_random.bit_generator.state = state["observation_space"]


def save_checkpoint(model: BaseAlgorithm, path: str | os.PathLike) -> Path:
    """
    Write a checkpoint of ``model`` (and its replay buffer, random-number states and env state) atomically.

    :param model: The model, typically from a callback between two rollouts
    :param path: Target file (conventionally ``*.ckpt``); its folder is created if needed
    :return: The path written
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    members: dict[str, bytes] = {}
    buffer = io.BytesIO()
    model.save(buffer)
    members["model.zip"] = buffer.getvalue()
    if isinstance(model, OffPolicyAlgorithm) and model.replay_buffer is not None:
        buffer = io.BytesIO()
        model.save_replay_buffer(buffer)
        members["replay_buffer.pkl"] = buffer.getvalue()
    env_state = capture_env_state(model.env)
    if not env_state["captured"] or env_state["skipped"]:
        warnings.warn(
            f"Checkpoint {path}: part of the environment state cannot be captured ({', '.join(env_state['skipped'])}); "
            "a resumed run continues the episode in progress only where it was captured",
            stacklevel=2,
        )
    members["state.pkl"] = cloudpickle.dumps({"rng": _rng_state(model), "env": env_state})
    manifest = {
        "format": CHECKPOINT_FORMAT,
        "algorithm": f"{type(model).__module__}.{type(model).__qualname__}",
        "num_timesteps": int(model.num_timesteps),
        "env_captured": bool(env_state["captured"]),
        "skipped": env_state["skipped"],
        "sha256": {name: hashlib.sha256(data).hexdigest() for name, data in members.items()},
    }
    fd, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            with zipfile.ZipFile(handle, "w", compression=zipfile.ZIP_DEFLATED) as archive:
                for name, data in members.items():
                    archive.writestr(name, data)
                archive.writestr(MANIFEST, json.dumps(manifest, indent=2))  # last: a file without it is incomplete
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    return path


def read_checkpoint(path: str | os.PathLike) -> tuple[dict[str, Any], dict[str, bytes]]:
    """
    Read and verify a checkpoint archive.

    :param path: Checkpoint file
    :return: ``(manifest, members)``
    :raises ValueError: If the file is not a complete, intact checkpoint
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"No checkpoint at {path}")
    try:
        with zipfile.ZipFile(path) as archive:
            manifest = json.loads(archive.read(MANIFEST))
            members = {name: archive.read(name) for name in manifest["sha256"]}
    except (zipfile.BadZipFile, KeyError, EOFError, json.JSONDecodeError, OSError) as error:
        raise ValueError(f"{path} is not a complete checkpoint (truncated or corrupted): {error}") from error
    if manifest.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path} has checkpoint format {manifest.get('format')!r}; this version reads {CHECKPOINT_FORMAT}")
    for name, digest in manifest["sha256"].items():
        if hashlib.sha256(members[name]).hexdigest() != digest:
            raise ValueError(f"{path}: member {name} does not match its checksum (corrupted checkpoint)")
    return manifest, members


def load_checkpoint(path: str | os.PathLike, env: gym.Env | VecEnv | str | None = None, **kwargs: Any) -> BaseAlgorithm:
    """
    Load a checkpoint written by :func:`save_checkpoint` and restore everything needed to continue the run exactly
    with ``model.learn(remaining, reset_num_timesteps=False)``.

    :param path: Checkpoint file
    :param env: The environment to continue in: an env id (made as the algorithm would make it), a ``gym.Env`` or
        a ``VecEnv`` of the same structure as the checkpointed one. ``None`` loads the model without an env
        (the env state is then not restored).
    :param kwargs: Passed on to the algorithm's ``load`` (e.g. ``device``)
    :return: The model
    """
    manifest, members = read_checkpoint(path)
    module_name, _, class_name = manifest["algorithm"].rpartition(".")
    algorithm_class: type[BaseAlgorithm] = getattr(importlib.import_module(module_name), class_name)
    if isinstance(env, str):
        env = maybe_make_env(env, verbose=0)
    # force_reset=False keeps the saved _last_obs: the episode in progress goes on instead of a new reset.
    model = algorithm_class.load(io.BytesIO(members["model.zip"]), env=env, force_reset=False, **kwargs)
    if "replay_buffer.pkl" in members and isinstance(model, OffPolicyAlgorithm):
        model.load_replay_buffer(io.BytesIO(members["replay_buffer.pkl"]), truncate_last_traj=False)
    state = pickle.loads(members["state.pkl"])
    if model.env is not None and state["env"]["captured"]:
        restore_env_state(model.env, state["env"])
    elif model.env is not None:
        # The episode in progress cannot be continued: start new episodes.
        model._last_obs = None  # type: ignore[assignment]
    _set_rng_state(model, state["rng"])
    return model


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


def _checkpoint_step(path: Path) -> int:
    try:
        return int(path.stem.rsplit("_", 2)[-2])
    except (IndexError, ValueError):
        return -1
