"""Save a model with everything a run needs to continue exactly, and load it back."""

from __future__ import annotations

import importlib
import io
import os
import pickle
import random
import warnings
from pathlib import Path
from typing import Any

import cloudpickle
import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm, maybe_make_env
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import VecEnv

from sb3_diffrep.checkpoint.archive import MODEL, REPLAY_BUFFER, STATE, read_checkpoint, write_archive
from sb3_diffrep.checkpoint.env_state import capture_env_state, restore_env_state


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
    members: dict[str, bytes] = {}
    buffer = io.BytesIO()
    model.save(buffer)
    members[MODEL] = buffer.getvalue()
    if isinstance(model, OffPolicyAlgorithm) and model.replay_buffer is not None:
        buffer = io.BytesIO()
        model.save_replay_buffer(buffer)
        members[REPLAY_BUFFER] = buffer.getvalue()
    env_state = capture_env_state(model.env)
    if not env_state["captured"] or env_state["skipped"]:
        warnings.warn(
            f"Checkpoint {path}: part of the environment state cannot be captured ({', '.join(env_state['skipped'])}); "
            "a resumed run continues the episode in progress only where it was captured",
            stacklevel=2,
        )
    # RecurrentPPO keeps the LSTM states of the episodes in progress out of its saved data and zeroes them in
    # _setup_model (which load calls): they travel here, so a resumed rollout goes on with the same memory.
    lstm_states = getattr(model, "_last_lstm_states", None)
    members[STATE] = cloudpickle.dumps({"rng": _rng_state(model), "env": env_state, "lstm_states": lstm_states})
    info = {
        "algorithm": f"{type(model).__module__}.{type(model).__qualname__}",
        "num_timesteps": int(model.num_timesteps),
        "env_captured": bool(env_state["captured"]),
        "skipped": env_state["skipped"],
    }
    return write_archive(path, members, info)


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
    model = algorithm_class.load(io.BytesIO(members[MODEL]), env=env, force_reset=False, **kwargs)
    if REPLAY_BUFFER in members and isinstance(model, OffPolicyAlgorithm):
        model.load_replay_buffer(io.BytesIO(members[REPLAY_BUFFER]), truncate_last_traj=False)
    state = pickle.loads(members[STATE])
    if model.env is not None and state["env"]["captured"]:
        restore_env_state(model.env, state["env"])
    elif model.env is not None:
        # The episode in progress cannot be continued: start new episodes.
        model._last_obs = None  # type: ignore[assignment]
    if state.get("lstm_states") is not None:
        model._last_lstm_states = _to_device(state["lstm_states"], model.device)  # type: ignore[attr-defined]
    _set_rng_state(model, state["rng"])
    return model


def _to_device(states: Any, device: th.device) -> Any:
    """:return: ``states`` (tensors in nested named tuples, as RecurrentPPO's ``RNNStates``) moved to ``device``"""
    if isinstance(states, th.Tensor):
        return states.to(device)
    items = [_to_device(item, device) for item in states]
    return type(states)(*items) if hasattr(states, "_fields") else type(states)(items)
