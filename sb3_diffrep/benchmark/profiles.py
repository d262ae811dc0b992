"""
Named benchmark campaigns (``profiles.yml``, or a file of the user's with ``--profile-file``): what is trained
(labels), on which tasks, for how long, and how it is evaluated.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Any

import rl_zoo3
import yaml
from rl_zoo3.utils import get_class_by_name
from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_diffrep.benchmark.config import zoo_entry
from sb3_diffrep.diffrep_sac import REFERENCE_SAC_KWARGS
from sb3_diffrep.registry import ALGORITHMS


@dataclasses.dataclass(frozen=True)
class Label:
    """
    What the runs of a label train.

    :param algo: Algorithm name: its YAML (our shipped one for ``diffrep_sac``, rl_zoo3's ``<algo>.yml`` otherwise,
        see :func:`~sb3_diffrep.benchmark.config.zoo_entry`) and, unless ``algorithm`` is given, its class
    :param entry: A function of the env id giving the raw YAML entry, instead of ``zoo_entry(algo, env_id)``
        (a module-level function, so that the label can be sent to worker processes)
    :param algorithm: The class, instead of ``ALGORITHMS[algo]``
    :param task: Task-definition keys (``frame_stack``, ``env_kwargs``, ``env_wrapper``) over the shipped entry's
        (:func:`~sb3_diffrep.benchmark.config.task_entry`); ``None`` removes the key (e.g. ``frame_stack: None``: no
        history)
    :param drop_keys: Constructor arguments removed from the preprocessed entry (the class default applies)
    :param drop_policy_kwargs: ``policy_kwargs`` keys removed from the preprocessed entry (the class default applies)
    :param overrides: Constructor arguments over the preprocessed entry (see
        :func:`~sb3_diffrep.benchmark.config.merge_kwargs`)
    :param description: What the label is, for the docs and the summary
    """

    algo: str
    entry: Callable[[str], dict[str, Any]] | None = None
    algorithm: type[BaseAlgorithm] | None = None
    task: dict[str, Any] = dataclasses.field(default_factory=dict, hash=False)
    drop_keys: tuple[str, ...] = ()
    drop_policy_kwargs: tuple[str, ...] = ()
    overrides: dict[str, Any] = dataclasses.field(default_factory=dict, hash=False)
    description: str = ""

    def raw_entry(self, env_id: str) -> dict[str, Any]:
        """:return: The label's YAML entry for the task, not preprocessed"""
        return self.entry(env_id) if self.entry is not None else zoo_entry(self.algo, env_id)

    @property
    def algorithm_class(self) -> type[BaseAlgorithm]:
        """The class trained."""
        return self.algorithm or ALGORITHMS[self.algo]


@dataclasses.dataclass
class Profile:
    """
    A named benchmark configuration.

    :param envs: Gymnasium id → env steps per run (the budget of every label without its own, see ``budgets``)
    :param seeds: Number of seeds (0 .. K-1)
    :param eval_freq: Env steps between evaluations (and the last step of each run)
    :param eval_episodes: Deterministic episodes per evaluation
    :param window: Env steps of the final window of the paper's statistic
    :param algos: Algorithms run when neither ``--algos`` nor the profile's ``labels`` say otherwise
    :param labels: Run label → what it trains; ``None``: the labels come from ``algos`` (and ``--algos``)
    :param budgets: Run label → (Gymnasium id → env steps): the label runs on these envs of the profile only, with
        these budgets; labels not listed run on every env with its ``envs`` budget
    :param algo_overrides: Algorithm → constructor arguments over its entry, for the labels made from ``algos``
        (``--diffrep-kwargs``/``--baseline-kwargs`` go over them)
    :param read_at: Env steps at which the summary and the overview also read every label, besides the budgets (e.g.
        the paper's 50K and 100K of a 200K campaign); not part of any run's settings
    :param headline: Labels of ``labels`` shown beside the algorithms' own labels in the overview's headline table,
        ``overview.png`` and ``curves.png`` (e.g. the subject of a campaign that is a label with overrides; every label
        is in the ``*_variants`` figures and the other tables anyway); not part of any run's settings
    """

    envs: dict[str, int]
    seeds: int
    eval_freq: int
    eval_episodes: int
    window: int
    algos: tuple[str, ...] = ("diffrep_sac", "sac", "tqc", "crossq")
    labels: dict[str, Label] | None = None
    budgets: dict[str, dict[str, int]] = dataclasses.field(default_factory=dict)
    algo_overrides: dict[str, dict[str, Any]] = dataclasses.field(default_factory=dict)
    read_at: tuple[int, ...] = ()
    headline: tuple[str, ...] = ()

    def budget(self, label: str, env_id: str) -> int | None:
        """:return: The env steps of ``label`` on ``env_id`` (an env of the profile), ``None`` if it does not run there"""
        if label in self.budgets:
            return self.budgets[label].get(env_id)
        return self.envs.get(env_id)


#: The SAC-loop arguments a DiffRepSAC YAML entry may set that SAC takes too (SB3 2.9's SAC less policy, env,
#: policy_kwargs and the logging/device arguments).
SAC_LOOP_ARGUMENTS = tuple(
    "learning_rate buffer_size learning_starts batch_size tau gamma train_freq gradient_steps action_noise "
    "replay_buffer_class replay_buffer_kwargs optimize_memory_usage n_steps ent_coef target_update_interval "
    "target_entropy use_sde sde_sample_freq use_sde_at_warmup".split()
)

#: The SAC loop of the NeurIPS 2024 reference code (haotiansun14/rl-rep): warm-up 25K, initial temperature 0.1,
#: target update every 2nd gradient step, batch 256 (``REFERENCE_SAC_KWARGS["neurips2024"]`` without its ``gamma``,
#: 0.99 in every entry it applies to); the ``*_loop2024`` labels and the paper profile keep it.
REFERENCE_LOOP_2024: dict[str, Any] = {
    key: value for key, value in REFERENCE_SAC_KWARGS["neurips2024"].items() if key != "gamma"
}


def sac_loop_entry(env_id: str) -> dict[str, Any]:
    """
    rl_zoo3's SAC entry for the task with DiffRepSAC's reference SAC loop: every SAC constructor argument the shipped
    ``diffrep_sac`` entry sets (for the MuJoCo tasks ``learning_starts``, ``ent_coef``, ``target_update_interval``,
    ``batch_size``, ``buffer_size``), then :data:`REFERENCE_LOOP_2024`; not its ``policy_kwargs`` (DiffRepSAC's networks).

    :param env_id: Gymnasium id
    :return: The raw entry
    """
    shipped = zoo_entry("diffrep_sac", env_id)
    sac_settings = {key: value for key, value in shipped.items() if key in SAC_LOOP_ARGUMENTS}
    return {**zoo_entry("sac", env_id), **sac_settings, **REFERENCE_LOOP_2024}


#: RecurrentPPO's settings over rl_zoo3's recurrent MuJoCo entry (``ppo_lstm.yml``, ``HalfCheetahBulletEnv-v0``: 16
#: envs x 256 steps per rollout, minibatches of 128, 10 epochs): one training env, as every label of the benchmark,
#: rollouts of 2048 steps (SB3 PPO's default) and the zoo's minibatch size (each transition reused as often there).
PPO_LSTM_ROLLOUT: dict[str, Any] = dict(n_envs=1, n_steps=2048, batch_size=128)


def ppo_lstm_entry(env_id: str) -> dict[str, Any]:
    """
    sb3-contrib RecurrentPPO (``MlpLstmPolicy``) with rl_zoo3's recurrent MuJoCo settings: the zoo's ``ppo_lstm.yml``
    entry for ``HalfCheetahBulletEnv-v0`` (its PyBullet locomotion tasks': ``normalize``, gamma 0.99, GAE lambda 0.9,
    10 epochs, learning rate 3e-4, clip range 0.2, an LSTM of 128 units for the actor and one for the critic, no hidden
    layers after it, ReLU, no orthogonal init) with :data:`PPO_LSTM_ROLLOUT`. The zoo has no Gymnasium MuJoCo entry.

    :param env_id: Gymnasium id (the entry is the same for every task)
    :return: The raw entry
    """
    entries = yaml.safe_load((Path(rl_zoo3.__file__).parent / "hyperparams" / "ppo_lstm.yml").read_text())
    return {**entries["HalfCheetahBulletEnv-v0"], **PPO_LSTM_ROLLOUT}


#: The entry functions a label may name (``entry: sac_loop``): module-level, so labels travel to worker processes.
ENTRIES: dict[str, Callable[[str], dict[str, Any]]] = {"sac_loop": sac_loop_entry, "ppo_lstm": ppo_lstm_entry}

#: The shipped campaigns' file.
PROFILES_PATH = Path(__file__).with_name("profiles.yml")


def _check_type(definition: dict[str, Any], key: str, kind: type, where: str) -> None:
    """Refuse ``definition[key]`` if it is set and not a ``kind`` (e.g. ``drop_keys: critic_trains_psi``, not a list)."""
    if key in definition and not isinstance(definition[key], kind):
        raise ValueError(f"{where}: {key} must be a {'list' if kind is list else 'mapping'}, got {definition[key]!r}")


def _label(definition: dict[str, Any], where: str) -> Label:
    """:return: A label of a profiles file (see ``profiles.yml``); ``where`` names it in errors"""
    fields = {field.name for field in dataclasses.fields(Label)}
    if not isinstance(definition, dict) or "algo" not in definition or set(definition) - fields:
        raise ValueError(f"{where}: a label is a mapping with algo and some of {sorted(fields)}, got {definition!r}")
    label = dict(definition)
    for key, kind in (("drop_keys", list), ("drop_policy_kwargs", list), ("task", dict), ("overrides", dict)):
        _check_type(label, key, kind, where)
    if "entry" in label:
        if label["entry"] not in ENTRIES:
            raise ValueError(f"{where}: entry {label['entry']!r} is not one of {sorted(ENTRIES)}")
        label["entry"] = ENTRIES[label["entry"]]
    if "algorithm" in label:
        label["algorithm"] = get_class_by_name(label["algorithm"])
    for key in ("drop_keys", "drop_policy_kwargs"):
        label[key] = tuple(label.get(key, ()))
    return Label(**label)


def load_profiles(path: Path = PROFILES_PATH) -> dict[str, Profile]:
    """
    :param path: A profiles file (the shipped ``profiles.yml`` describes the form)
    :return: Its profiles by name
    :raises ValueError: For a profile or label it cannot read (the message names the file and the entry)
    """
    profiles = {}
    content = yaml.safe_load(path.read_text())
    if not isinstance(content, dict):
        raise ValueError(f"{path}: a profiles file is a mapping of profile names to profiles")
    for name, definition in content.items():
        where = f"{path}: profile {name!r}"
        if not isinstance(definition, dict) or not isinstance(definition.get("envs"), dict):
            raise ValueError(f"{where}: a profile is a mapping with envs ({{env id: env steps}}), got {definition!r}")
        definition = dict(definition)
        kinds = {"labels": dict, "budgets": dict, "algos": list, "algo_overrides": dict, "read_at": list, "headline": list}
        for key, kind in kinds.items():
            _check_type(definition, key, kind, where)
        if not all(isinstance(step, int) and step > 0 for step in definition.get("read_at", [])):
            raise ValueError(
                f"{where}: read_at must be a list of env steps (positive integers), got {definition['read_at']!r}"
            )
        labels = definition.pop("labels", None)
        if labels is not None:
            labels = {label: _label(value, f"{where}, label {label!r}") for label, value in labels.items()}
        unknown = [label for label in definition.get("headline", []) if label not in (labels or {})]
        if unknown:
            raise ValueError(f"{where}: headline names {unknown}, not labels of the profile ({list(labels or {})})")
        budgets = {
            label: budget if isinstance(budget, dict) else dict.fromkeys(definition["envs"], budget)
            for label, budget in definition.pop("budgets", {}).items()
        }
        for key in ("algos", "read_at", "headline"):
            if key in definition:
                definition[key] = tuple(definition[key])
        try:
            profiles[name] = Profile(**definition, labels=labels, budgets=budgets)
        except TypeError as error:
            raise ValueError(f"{where}: {error}") from None
    return profiles


#: The shipped profiles (``profiles.yml``).
PROFILES: dict[str, Profile] = load_profiles()

#: Settings of a run without ``--profile``.
AD_HOC_PROFILE = Profile(envs={}, seeds=3, eval_freq=5000, eval_episodes=10, window=10_000)
