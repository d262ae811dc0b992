"""
Capture and restore what can be captured of a VecEnv's state, so that a resumed run continues the episodes in
progress.

Each layer is captured on its own: every ``VecEnvWrapper`` above the ``DummyVecEnv`` (``VecNormalize``'s running
statistics, ...), the ``DummyVecEnv``'s buffers and, for each of its envs, every ``gym.Wrapper`` down to the unwrapped
env (episode step counters, ``Monitor`` statistics, the env's ``np_random``, ...). A layer's state is its Python
attributes (``vars(layer)``) that pickle, except those that are no state of that layer; these are selected by type,
not by name (an attribute called ``model`` or ``data`` holding a counter or a learned model is captured):

* links to other objects of the run: the next layer (``env``, ``_env``, ``venv``, and any ``gym.Env`` or ``VecEnv``
  value) and the algorithm;
* modules (code, not state);
* MuJoCo's ``MjModel`` (built by the env, not changed by stepping it) and ``MjData``, whose full integration state
  is captured instead (``mujoco.mj_getState``) and written into the new env's own ``MjData`` on restore;
* render handles, rebuilt by the env when it renders: MuJoCo renderers (they hold the model and data) and the
  attributes named ``mujoco_renderer``, ``viewer``, ``_viewers`` or ``renderer``.

Attributes that do not pickle (Box2D worlds, pygame surfaces, ...) and envs living in other processes
(``SubprocVecEnv``) cannot be captured: they are listed in ``skipped``.
"""

from __future__ import annotations

import pickle
import sys
import types
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecEnvWrapper

# Links to the next layer (captured on its own).
# ``class_attributes``: SB3's VecEnvWrapper keeps its class's members there (``inspect.getmembers``), rebuilt with it.
_LINK_ATTRIBUTES = frozenset({"env", "_env", "venv", "class_attributes"})
# Render handles that envs rebuild when they render.
_RENDER_ATTRIBUTES = frozenset({"mujoco_renderer", "viewer", "_viewers", "renderer"})
_MUJOCO_RENDERING_MODULE = "gymnasium.envs.mujoco.mujoco_rendering"
# The DummyVecEnv attributes that hold the state of its envs' last step.
_DUMMY_VEC_ENV_ATTRIBUTES = ("_seeds", "_options", "buf_obs", "buf_dones", "buf_rews", "buf_infos")


def _is_picklable(value: Any) -> bool:
    try:
        pickle.dumps(value)
    except Exception:
        return False
    return True


def _is_mujoco(value: Any, *class_names: str) -> bool:
    """Whether ``value`` is one of MuJoCo's ``class_names`` (no env holds one unless ``mujoco`` was imported)."""
    mujoco = sys.modules.get("mujoco")
    return mujoco is not None and isinstance(value, tuple(getattr(mujoco, name) for name in class_names))


def _is_not_state(name: str, value: Any) -> bool:
    """Whether a layer's attribute is left out of its captured attributes (see the module docstring)."""
    if name in _LINK_ATTRIBUTES or name in _RENDER_ATTRIBUTES:
        return True
    if isinstance(value, gym.Env | VecEnv | BaseAlgorithm | types.ModuleType) or _is_mujoco(value, "MjModel", "MjData"):
        return True
    rendering = sys.modules.get(_MUJOCO_RENDERING_MODULE)
    return rendering is not None and isinstance(value, rendering.MujocoRenderer)


def _get_physics(data: Any) -> np.ndarray:
    """The full integration state of a MuJoCo ``MjData`` (time, positions, velocities, actuators, mocap, ...)."""
    import mujoco

    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    physics = np.empty(mujoco.mj_stateSize(data.model, spec))
    mujoco.mj_getState(data.model, data, physics, spec)
    return physics


def _set_physics(data: Any, physics: np.ndarray, where: str) -> None:
    """Write a state from :func:`_get_physics` into ``data`` and recompute the derived quantities."""
    import mujoco

    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    if not _is_mujoco(data, "MjData") or mujoco.mj_stateSize(data.model, spec) != physics.size:
        raise ValueError(f"{where} is not a MuJoCo MjData of the checkpointed model (a state of size {physics.size})")
    mujoco.mj_setState(data.model, data, physics, spec)
    mujoco.mj_forward(data.model, data)


def _layers(env: gym.Env) -> list[gym.Env]:
    layers = [env]
    while isinstance(layers[-1], gym.Wrapper):
        layers.append(layers[-1].env)
    return layers


def _capture_layer(layer: Any, skipped: list[str], where: str) -> dict[str, Any]:
    state: dict[str, Any] = {"class": type(layer).__qualname__, "bases": _class_names(layer), "attributes": {}}
    physics: dict[str, np.ndarray] = {}
    for name, value in vars(layer).items():
        if _is_mujoco(value, "MjData"):
            physics[name] = _get_physics(value)
        elif _is_not_state(name, value):
            continue
        elif _is_picklable(value):
            state["attributes"][name] = value
        else:
            skipped.append(f"{where}.{name}")
    if physics:
        state["mujoco_state"] = physics
    return state


def _class_names(layer: Any) -> list[str]:
    """Names of the layer's class and its bases, up to (not including) ``gym.Wrapper`` / ``gym.Env``."""
    generic = {"Wrapper", "Env", "Generic", "object", "RecordConstructorArgs"}
    return [cls.__qualname__ for cls in type(layer).__mro__ if cls.__qualname__ not in generic]


def _restore_layer(layer: Any, state: dict[str, Any], where: str) -> None:
    # The same class, or one derived from the other: rl_zoo3 replaces gymnasium's TimeLimit by a subclass
    # (PatchedTimeLimit) when it is imported, so one run may write what another, without the zoo, reads.
    ours = _class_names(layer)
    if state["class"] not in ours and type(layer).__qualname__ not in state.get("bases", [state["class"]]):
        raise ValueError(f"Environment layer {where} is a {type(layer).__qualname__}, the checkpoint holds a {state['class']}")
    vars(layer).update(state["attributes"])
    physics = state.get("mujoco_state", {})
    if isinstance(physics, np.ndarray):
        # Checkpoints written before the MjData was found by type hold one state, that of ``layer.data``.
        physics = {"data": physics}
    for name, values in physics.items():
        _set_physics(getattr(layer, name, None), values, f"{where}.{name}")


def capture_env_state(env: VecEnv | None) -> dict[str, Any]:
    """
    Capture what can be captured of a VecEnv's state (see the module docstring).

    :param env: The model's env
    :return: ``{"captured": bool, "skipped": [...], "wrappers": [...], "envs": [...] | None, "vec": {...}}``:
        ``captured`` is False when the envs are not in a ``DummyVecEnv`` (or there is no env); ``skipped`` names what
        could not be captured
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
    result["vec"] = {name: getattr(venv, name) for name in _DUMMY_VEC_ENV_ATTRIBUTES}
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
    :raises ValueError: If the env's layers differ from the checkpointed ones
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
