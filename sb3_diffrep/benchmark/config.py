"""From a zoo YAML entry to constructor keyword arguments and env settings."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch as th
import yaml
from torch import nn

from sb3_diffrep.envs import base_env_id
from sb3_diffrep.zoo import shipped_config_path

# Zoo-only YAML keys: not constructor arguments.
_ZOO_KEYS = {"n_timesteps", "n_envs", "policy", "env_kwargs", "frame_stack"}
_UNSUPPORTED_ZOO_KEYS = {"normalize", "env_wrapper", "vec_env_wrapper", "callback", "noise_type", "noise_std"}


def zoo_entry(algo: str, env_id: str) -> dict[str, Any]:
    """
    The hyperparameters an algorithm takes for a task: our shipped YAML for ``diffrep_sac``, rl_zoo3's YAML
    (the ``-v4`` entry for a ``-v5`` id, then ``default``) for the baselines.

    :param algo: Algorithm name
    :param env_id: Gymnasium id
    :return: The YAML entry (not preprocessed)
    """
    if algo == "diffrep_sac":
        path = shipped_config_path()
    else:
        import rl_zoo3

        path = Path(rl_zoo3.__file__).parent / "hyperparams" / f"{algo}.yml"
    entries = yaml.safe_load(path.read_text())
    base_id = base_env_id(env_id)  # a -MaskedVel-v5 POMDP takes its task's hyperparameters
    for key in dict.fromkeys((env_id, base_id, base_id.replace("-v5", "-v4"), "default")):
        if key in entries:
            return dict(entries[key])
    raise ValueError(f"No entry for {env_id} (nor a default) in {path}")


def evaluate_kwargs(text: str) -> dict[str, Any]:
    """
    :param text: A Python expression for a dict of keyword arguments, as in the zoo YAML (``"dict(net_arch=[64])"``);
        ``dict``, ``nn`` (``torch.nn``) and ``th`` (``torch``) are in scope
    :return: The dict
    """
    return eval(text, {"dict": dict, "nn": nn, "th": th})


def constructor_kwargs(entry: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """
    Turn a zoo entry into constructor keyword arguments and env kwargs.

    :param entry: A YAML entry
    :return: ``(kwargs, env_kwargs)``; ``env_kwargs`` also holds ``frame_stack`` when the entry stacks frames
    """
    unsupported = _UNSUPPORTED_ZOO_KEYS & entry.keys()
    if unsupported:
        raise ValueError(f"The benchmark does not handle the zoo keys {sorted(unsupported)}")
    kwargs = {key: value for key, value in entry.items() if key not in _ZOO_KEYS}
    if isinstance(kwargs.get("policy_kwargs"), str):
        kwargs["policy_kwargs"] = evaluate_kwargs(kwargs["policy_kwargs"])
    for key, value in list(kwargs.items()):
        if isinstance(value, str) and value.startswith("lin_"):
            from rl_zoo3.utils import linear_schedule

            kwargs[key] = linear_schedule(float(value[4:]))
    if isinstance(kwargs.get("train_freq"), list):
        kwargs["train_freq"] = tuple(kwargs["train_freq"])
    env_kwargs = dict(entry.get("env_kwargs") or {})
    if entry.get("frame_stack"):
        env_kwargs["frame_stack"] = int(entry["frame_stack"])
    return kwargs, env_kwargs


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
