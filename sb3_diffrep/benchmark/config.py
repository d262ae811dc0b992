"""
From a zoo YAML entry to constructor keyword arguments and envs, by rl_zoo3's own preprocessing.

:class:`ZooEntry` is the zoo entry point's ``ExperimentManager`` (:class:`sb3_diffrep.zoo.DiffRepExperimentManager`,
rl_zoo3's with this package's fixes: the evaluation env on the entry's ``env_kwargs``, ``ParallelTrainCallback`` for
every algorithm) used as a preprocessor: its ``_preprocess_hyperparams``
(``lin_``/constant schedules, ``train_freq`` lists, ``normalize``, ``policy_kwargs``/``replay_buffer_class``/
``replay_buffer_kwargs`` strings, ``monitor_kwargs``, ``env_kwargs``, ``frame_stack``, dotted ``policy`` paths,
``env_wrapper``, ``vec_env_wrapper``, ``callback``), its ``_preprocess_action_noise`` (``noise_type``/``noise_std``)
and its ``create_envs`` (``Monitor``, the wrappers, ``VecNormalize`` with the entry's ``gamma``, ``VecFrameStack``,
``VecTransposeImage``) run unchanged, so an entry means in the benchmark what it means in the zoo.
"""

from __future__ import annotations

import argparse
import copy
import functools
import os
import re
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import torch as th
import yaml
from stable_baselines3.common.vec_env import VecEnv
from torch import nn

from sb3_diffrep.envs import base_env_id, register_robotics_envs
from sb3_diffrep.registry import DIFFREP_ALGORITHMS
from sb3_diffrep.zoo import DiffRepExperimentManager, shipped_config_path

#: Keys of the task definition: taken from the shipped ``diffrep_sac`` entry for every algorithm, where it sets them.
TASK_KEYS = ("env_kwargs", "frame_stack", "env_wrapper")

#: The zoo keys of an entry that change a run without being constructor arguments: part of a run's settings (as the
#: YAML gives them) where the entry sets them.
WRAPPER_KEYS = ("env_wrapper", "vec_env_wrapper", "callback")


def _earlier_versions(env_id: str, keys: list[str]) -> list[str]:
    """:return: Keys of the same env name with a lower version, highest first (``FetchReach-v4`` → ``FetchReach-v1``)"""
    match = re.fullmatch(r"(.+)-v(\d+)", env_id)
    if match is None:
        return []
    name, version = match.group(1), int(match.group(2))
    versions = [int(key.rsplit("-v", 1)[1]) for key in keys if re.fullmatch(re.escape(name) + r"-v\d+", key)]
    return [f"{name}-v{v}" for v in sorted(versions, reverse=True) if v < version]


def zoo_entry(algo: str, env_id: str) -> dict[str, Any]:
    """
    The hyperparameters an algorithm takes for a task: our shipped YAML for the Diff-SR algorithms (``diffrep_sac``,
    ``diffrep_crossq``, ``diffrep_td3``), rl_zoo3's YAML for the others; the task's own entry, else the entry of the
    newest earlier version of the task (the zoo ships ``-v4`` MuJoCo and ``-v1`` Fetch keys only), else ``default``. A
    ``-MaskedVel-v5`` POMDP takes its task's entry.

    :param algo: Algorithm name
    :param env_id: Gymnasium id
    :return: The YAML entry (not preprocessed)
    """
    if algo in DIFFREP_ALGORITHMS:
        path = shipped_config_path(algo)
    else:
        import rl_zoo3

        path = Path(rl_zoo3.__file__).parent / "hyperparams" / f"{algo}.yml"
    entries = yaml.safe_load(path.read_text())
    base_id = base_env_id(env_id)
    for key in dict.fromkeys((env_id, base_id, *_earlier_versions(base_id, list(entries)), "default")):
        if key in entries:
            return dict(entries[key])
    raise ValueError(f"No entry for {env_id} (nor a default) in {path}")


def task_entry(label_entry: dict[str, Any], env_id: str, task: dict[str, Any] | None = None) -> dict[str, Any]:
    """
    :param label_entry: An algorithm's YAML entry for the task
    :param env_id: Gymnasium id
    :param task: Task-definition keys (:data:`TASK_KEYS`) over the shipped entry's; a ``None`` value removes the key
    :return: The entry with the task definition (:data:`TASK_KEYS`) of the shipped entry where that one sets them:
        every algorithm sees the same observations (e.g. Ant-v5's 27-dim observation, a POMDP's frame stack), unless
        ``task`` says otherwise (e.g. RecurrentPPO without the frame stack, a history-length ablation)
    :raises ValueError: If ``task`` sets a key that is not a task-definition key
    """
    task = task or {}
    unknown = set(task) - set(TASK_KEYS)
    if unknown:
        raise ValueError(f"task keys must be among {TASK_KEYS}, got {sorted(unknown)}")
    shipped = zoo_entry("diffrep_sac", env_id)
    entry = {**label_entry, **{key: shipped[key] for key in TASK_KEYS if key in shipped}, **task}
    return {key: value for key, value in entry.items() if not (key in task and value is None)}


def evaluate_kwargs(text: str) -> dict[str, Any]:
    """
    :param text: A Python expression for a dict of keyword arguments, as in the zoo YAML (``"dict(net_arch=[64])"``);
        ``dict``, ``nn`` (``torch.nn``) and ``th`` (``torch``) are in scope
    :return: The dict
    """
    return eval(text, {"dict": dict, "nn": nn, "th": th})


def merge_kwargs(base: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    """
    :param base: Constructor keyword arguments (from a YAML entry)
    :param overrides: Arguments that replace them; a ``policy_kwargs`` dict is merged key by key
    :return: The merged arguments (the inputs are not modified)
    """
    merged = {**base, **overrides}
    if "policy_kwargs" in overrides:
        merged["policy_kwargs"] = {**(base.get("policy_kwargs") or {}), **overrides["policy_kwargs"]}
    return merged


class EpisodeEndCheck(gym.Wrapper):
    """
    The outermost wrapper of a benchmark env whose entry sets ``env_wrapper``. The zoo puts the entry's wrappers above
    the ``Monitor`` (``make_vec_env``), and SB3's ``evaluate_policy`` counts the episodes the ``Monitor`` saw end: an
    episode that a wrapper ends (a shorter ``TimeLimit``) is never counted, so an evaluation would never end. Such an
    episode end raises a ``ValueError`` that says so, at the first one.

    :param env: The env below the entry's wrappers
    :param wrapper: The zoo's ``env_wrapper`` function, applied to ``env`` first
    :param env_id: Gymnasium id (for the message)
    :param wrappers: The entry's ``env_wrapper`` (for the message)
    """

    def __init__(self, env: gym.Env, wrapper: Callable[[gym.Env], gym.Env], env_id: str, wrappers: Any) -> None:
        super().__init__(wrapper(env))
        self.env_id, self.wrappers = env_id, repr(wrappers)

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        observation, reward, terminated, truncated, info = self.env.step(action)
        if (terminated or truncated) and "episode" not in info:
            raise ValueError(
                f"{self.env_id}: the entry's env_wrapper {self.wrappers} ended an episode that the Monitor below it did "
                "not see end (the zoo applies env_wrapper above the Monitor), so SB3's evaluate_policy would never "
                "count it and an evaluation would never end. Set an episode length with env_kwargs: "
                "{max_episode_steps: N} (gym.make applies it below the Monitor), or register an env id whose wrappers "
                "end the episode"
            )
        return observation, reward, terminated, truncated, info


class ZooEntry(DiffRepExperimentManager):
    """
    A YAML entry preprocessed by the zoo entry point's ``ExperimentManager`` (see the module docstring), and the envs it
    defines.

    What is not the zoo's: ``n_envs`` is not used (one training env for every algorithm, the benchmark's protocol);
    an episode ended by the entry's ``env_wrapper`` raises an error (:class:`EpisodeEndCheck`) instead of an
    evaluation that never ends; nothing is written (no log folder, no monitor files). Like the zoo, a
    ``vecnormalize.pkl`` found at ``<env id>/vecnormalize.pkl`` under the working directory would be loaded into the
    envs (``_maybe_normalize`` looks next to the ``-i`` agent, here none).

    :param algo: Algorithm name (the zoo's label; the class is chosen by the caller)
    :param env_id: Gymnasium id (registered)
    :param entry: The raw YAML entry
    :param n_timesteps: Env steps of the run (replaces the entry's ``n_timesteps``; 0 keeps it)
    """

    def __init__(self, algo: str, env_id: str, entry: dict[str, Any], n_timesteps: int = 0) -> None:
        if env_id not in gym.registry:
            register_robotics_envs()  # FetchReach-v4, ... (rl_zoo3 2.9 does not import gymnasium-robotics)
        # os.devnull as the log folder: the zoo only globs it for run ids here; nothing is created.
        super().__init__(argparse.Namespace(), algo, env_id, os.devnull, n_timesteps=n_timesteps, eval_freq=-1, verbose=0)
        entry = copy.deepcopy(entry)
        entry.setdefault("n_timesteps", n_timesteps)
        #: The entry's wrappers and callbacks as the YAML gives them (part of a run's settings, where set)
        self.wrapper_settings = {key: entry[key] for key in WRAPPER_KEYS if entry.get(key) is not None}
        hyperparams, self.env_wrapper, self.callbacks, self.vec_env_wrapper = self._preprocess_hyperparams(entry)
        if self.env_wrapper is not None:
            self.env_wrapper = functools.partial(
                EpisodeEndCheck, wrapper=self.env_wrapper, env_id=env_id, wrappers=self.wrapper_settings["env_wrapper"]
            )
        if self.n_envs != 1:
            warnings.warn(f"{algo} on {env_id}: the entry's n_envs={self.n_envs} is not used (one training env)")
        self.policy: str | type = hyperparams.pop("policy", "MlpPolicy")
        #: Constructor keyword arguments, before the action noise (which needs the env: :meth:`model_kwargs`)
        self.hyperparams = hyperparams

    def make_env(self, seed: int, eval_env: bool = False) -> VecEnv:
        """
        :param seed: Seed of the env
        :param eval_env: An evaluation env: ``VecNormalize`` (if any) with ``training=False, norm_reward=False``
        :return: A one-env ``VecEnv`` as the zoo makes it
        """
        self.seed = seed
        return self.create_envs(1, eval_env=eval_env, no_log=True)

    def model_kwargs(self, env: VecEnv) -> dict[str, Any]:
        """
        :param env: The training env (its action space sizes the action noise)
        :return: Constructor keyword arguments, with ``action_noise`` from ``noise_type``/``noise_std``
        """
        return self._preprocess_action_noise(dict(self.hyperparams), {}, env)
