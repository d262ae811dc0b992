"""
A run's specification: what it trains (a label on an env, built from the zoo entry), its seed, budget and evaluation,
and its identity, the digest of the settings that determine its result.

A run lives in ``<out>/runs/<env>/<label>@<digest8>/seed<k>.{csv,json,done}`` (its checkpoints in
``<checkpoint root>/<env>/<label>@<digest8>/seed<k>/``). The digest (:func:`run_digest`) covers the algorithm class,
the env, the env steps, the evaluation protocol and the effective settings as the run's ``seed<k>.json`` records them
(constructor arguments, policy, ``env_kwargs``, frame stack, normalization, and where the entry sets them its
``env_wrapper``, ``vec_env_wrapper`` and ``callback``), each written in one canonical form (:func:`canonical_repr`:
mappings in key order at every depth), so a label whose meaning changes files its new runs apart from the old ones,
settings that differ only in the order of their keys share a folder, and the digest of a run on record can be computed
from its JSON alone.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import VecEnv

from sb3_diffrep.benchmark.config import ZooEntry, merge_kwargs, task_entry
from sb3_diffrep.benchmark.profiles import Label

#: The evaluation env's seed is the training seed plus this.
EVAL_SEED_OFFSET = 10_000

#: The keys of a run's ``seed<k>.json`` that make its identity (:func:`run_digest`).
IDENTITY_KEYS = ("algorithm", "env", "steps", "eval_freq", "eval_episodes", "settings")


def run_digest(record: Mapping[str, Any]) -> str:
    """
    :param record: A run's ``seed<k>.json`` (or anything with the :data:`IDENTITY_KEYS`)
    :return: The first 8 hex digits of the SHA-256 of the identity keys as canonical JSON
    """
    identity = {key: record[key] for key in IDENTITY_KEYS}
    return hashlib.sha256(json.dumps(identity, sort_keys=True, separators=(",", ":")).encode()).hexdigest()[:8]


def canonical_repr(value: Any) -> str:
    """
    :param value: A setting
    :return: ``repr(value)`` with the items of every mapping (and set) in sorted order, at any depth: two settings that
        differ only in the order of their keys are written alike (``{'b': 1, 'a': 2}`` → ``{'a': 2, 'b': 1}``)
    """
    if isinstance(value, Mapping):
        items = sorted(value.items(), key=lambda item: (type(item[0]).__name__, repr(item[0])))
        return "{" + ", ".join(f"{canonical_repr(key)}: {canonical_repr(item)}" for key, item in items) + "}"
    if type(value) in (list, tuple):  # not a named tuple: its repr names its fields
        inner = ", ".join(canonical_repr(item) for item in value)
        if isinstance(value, list):
            return f"[{inner}]"
        return f"({inner},)" if len(value) == 1 else f"({inner})"
    if isinstance(value, (set, frozenset)) and value:
        return "{" + ", ".join(sorted(canonical_repr(item) for item in value)) + "}"
    return repr(value)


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
        :param device: The torch device (not a setting of the run: a run may resume on another device)
        :return: The model, built and seeded
        """
        return self.label.algorithm_class(self.entry.policy, self.env, seed=self.seed, **{**self.kwargs, "device": device})

    def settings(self) -> dict[str, str]:
        """
        :return: The effective settings as the run's JSON records them: strings (:func:`canonical_repr` of what is not
            a string), sorted by name
        """
        entry = self.entry
        settings = {
            "policy": entry.policy if isinstance(entry.policy, str) else entry.policy.__qualname__,
            **self.kwargs,
            "env_kwargs": entry.env_kwargs,
            "frame_stack": entry.frame_stack,
            "normalize": entry.normalize_kwargs if entry.normalize else False,
            **entry.wrapper_settings,
        }
        return {key: value if isinstance(value, str) else canonical_repr(value) for key, value in sorted(settings.items())}

    def close(self) -> None:
        """Close both envs."""
        self.env.close()
        self.eval_env.close()


def prepare_run(label: Label, env_id: str, seed: int, steps: int) -> PreparedRun:
    """
    The label's entry with the shipped entry's task definition (:func:`~sb3_diffrep.benchmark.config.task_entry`),
    preprocessed as the zoo does, less the label's dropped arguments and ``policy_kwargs`` keys, with its overrides.
    Short budgets: an off-policy algorithm's warm-up (``learning_starts``) is capped at a quarter of the run and its
    buffer at the run's length (an on-policy one takes its entry as it is).

    :param label: What to train
    :param env_id: Gymnasium id
    :param seed: Seed of training (the evaluation env's is ``seed + EVAL_SEED_OFFSET``)
    :param steps: Env steps
    :return: The prepared run (its envs are open)
    """
    entry = ZooEntry(label.algo, env_id, task_entry(label.raw_entry(env_id), env_id, label.task), n_timesteps=steps)
    env, eval_env = entry.make_env(seed), entry.make_env(seed + EVAL_SEED_OFFSET, eval_env=True)
    kwargs = {key: value for key, value in entry.model_kwargs(env).items() if key not in label.drop_keys}
    if label.drop_policy_kwargs and kwargs.get("policy_kwargs"):
        kwargs["policy_kwargs"] = {k: v for k, v in kwargs["policy_kwargs"].items() if k not in label.drop_policy_kwargs}
    kwargs = merge_kwargs(kwargs, label.overrides)
    if issubclass(label.algorithm_class, OffPolicyAlgorithm):
        kwargs["learning_starts"] = min(kwargs.get("learning_starts", 100), max(steps // 4, 1))
        kwargs["buffer_size"] = min(kwargs.get("buffer_size", 1_000_000), steps)
    return PreparedRun(label, entry, env, eval_env, kwargs, seed)


def run_settings(label: Label, env_id: str, steps: int) -> dict[str, str]:
    """:return: The effective settings of the label's runs on the env (the same for every seed; envs made and closed)"""
    prepared = prepare_run(label, env_id, 0, steps)
    try:
        return prepared.settings()
    finally:
        prepared.close()


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """
    One run (picklable: it travels to worker processes).

    :param name: The label's name (the readers' part of the folder name)
    :param label: What it trains
    :param env_id: Gymnasium id
    :param seed: Seed of training
    :param steps: Env steps
    :param eval_freq: Env steps between evaluations (and the last step)
    :param eval_episodes: Deterministic episodes per evaluation
    :param settings: Its effective settings (:func:`run_settings`)
    :param out: Results folder
    :param checkpoint_root: Folder of the run checkpoints
    :param checkpoint_freq: Env steps between checkpoints (0: none)
    :param device: torch device of the model
    """

    name: str
    label: Label
    env_id: str
    seed: int
    steps: int
    eval_freq: int
    eval_episodes: int
    settings: dict[str, str] = dataclasses.field(hash=False)
    out: Path
    checkpoint_root: Path
    checkpoint_freq: int = 0
    device: str = "auto"

    def record(self) -> dict[str, Any]:
        """:return: What the run's ``seed<k>.json`` says about it (its identity, the label and the seeds)"""
        algorithm = self.label.algorithm_class
        return {
            "label": self.name,
            "label_description": self.label.description,
            "algorithm": f"{algorithm.__module__}.{algorithm.__qualname__}",
            "env": self.env_id,
            "seed": self.seed,
            "eval_seed": self.seed + EVAL_SEED_OFFSET,
            "steps": self.steps,
            "eval_freq": self.eval_freq,
            "eval_episodes": self.eval_episodes,
            "settings": self.settings,
        }

    @property
    def folder_name(self) -> str:
        """``<label>@<digest8>``."""
        return f"{self.name}@{run_digest(self.record())}"

    @property
    def csv_path(self) -> Path:
        """``<out>/runs/<env>/<label>@<digest8>/seed<k>.csv`` (the JSON and the ``.done`` mark beside it)."""
        return self.out / "runs" / self.env_id / self.folder_name / f"seed{self.seed}.csv"

    @property
    def checkpoint_dir(self) -> Path:
        """``<checkpoint root>/<env>/<label>@<digest8>/seed<k>`` (its lock: the same path with ``.lock``)."""
        return self.checkpoint_root / self.env_id / self.folder_name / f"seed{self.seed}"

    @property
    def done(self) -> bool:
        """Whether the run finished (``<csv>.done``): it reached its budget."""
        return self.csv_path.with_suffix(".done").exists()

    @property
    def stopped(self) -> bool:
        """Whether a callback stopped the run short of its budget (``<csv>.stopped``): it ended, unfinished."""
        return self.csv_path.with_suffix(".stopped").exists()

    def __str__(self) -> str:
        return f"{self.env_id} {self.folder_name} seed {self.seed} ({self.steps} steps)"
