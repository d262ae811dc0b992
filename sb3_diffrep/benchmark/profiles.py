"""Named benchmark configurations: what is trained (labels), on which tasks, for how long, and how it is evaluated."""

from __future__ import annotations

import copy
import dataclasses
from pathlib import Path
from collections.abc import Callable
from typing import Any

import rl_zoo3
import yaml
from sb3_contrib import RecurrentPPO
from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_diffrep.benchmark.algorithms import RunIntervalSAC
from sb3_diffrep.benchmark.config import zoo_entry
from sb3_diffrep.diffrep_crossq.policies import DEFAULT_NET_ARCH
from sb3_diffrep.registry import ALGORITHMS
from sb3_diffrep.diffrep_sac import REFERENCE_SAC_KWARGS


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

    def budget(self, label: str, env_id: str) -> int | None:
        """:return: The env steps of ``label`` on ``env_id`` (an env of the profile), ``None`` if it does not run there"""
        if label in self.budgets:
            return self.budgets[label].get(env_id)
        return self.envs.get(env_id)


#: The SAC-loop arguments a DiffRepSAC YAML entry may set that SAC takes too (SB3 2.9's SAC less policy, env,
#: policy_kwargs and the logging/device arguments).
SAC_LOOP_ARGUMENTS = (
    "learning_rate",
    "buffer_size",
    "learning_starts",
    "batch_size",
    "tau",
    "gamma",
    "train_freq",
    "gradient_steps",
    "action_noise",
    "replay_buffer_class",
    "replay_buffer_kwargs",
    "optimize_memory_usage",
    "n_steps",
    "ent_coef",
    "target_update_interval",
    "target_entropy",
    "use_sde",
    "sde_sample_freq",
    "use_sde_at_warmup",
)


#: The SAC loop of the NeurIPS 2024 reference code (haotiansun14/rl-rep): warm-up 25K, initial temperature 0.1,
#: target update every 2nd gradient step, batch 256 (``REFERENCE_SAC_KWARGS["neurips2024"]`` without its ``gamma``,
#: 0.99 in every entry it applies to). The shipped MuJoCo entries used it in 0.1.x; the ``*_loop2024`` labels and the
#: paper profile keep it.
REFERENCE_LOOP_2024: dict[str, Any] = {
    key: value for key, value in REFERENCE_SAC_KWARGS["neurips2024"].items() if key != "gamma"
}


def sac_loop_entry(env_id: str) -> dict[str, Any]:
    """
    rl_zoo3's SAC entry for the task with DiffRepSAC's reference SAC loop: every SAC constructor argument the shipped
    ``diffrep_sac`` entry sets (for the MuJoCo tasks ``learning_starts``, ``ent_coef``, ``target_update_interval``,
    ``batch_size``, ``buffer_size``), read from the YAML, then :data:`REFERENCE_LOOP_2024`; not its ``policy_kwargs``
    (DiffRepSAC's networks).

    :param env_id: Gymnasium id
    :return: The raw entry
    """
    shipped = zoo_entry("diffrep_sac", env_id)
    sac_settings = {key: value for key, value in shipped.items() if key in SAC_LOOP_ARGUMENTS}
    return {**zoo_entry("sac", env_id), **sac_settings, **REFERENCE_LOOP_2024}


#: Seeds and evaluation of the CPU-sized profiles.
_SHORT_PROFILE: dict[str, Any] = dict(seeds=3, eval_freq=2000, eval_episodes=5, window=4000, algos=("diffrep_sac", "sac"))

#: The shipped entry's setting that the labels with ψ out of the critic's gradient drop (the library default applies).
_PSI_ROUTING = ("critic_trains_psi",)

#: The tasks of the standard profile.
STANDARD_ENVS = ("HalfCheetah-v5", "Hopper-v5", "Walker2d-v5", "Ant-v5")

#: The labels of the standard profile.
STANDARD_LABELS: dict[str, Label] = {
    "diffrep_sac": Label(
        "diffrep_sac",
        description="DiffRepSAC, the shipped zoo entry (its SAC loop is rl_zoo3's SAC entry's: warm-up 10K, initial "
        "temperature 1, target update every step; the critic's TD gradient trains ψ too, critic_trains_psi=True)",
    ),
    "diffrep_sac_psi_detached": Label(
        "diffrep_sac",
        drop_keys=_PSI_ROUTING,
        description="DiffRepSAC, the shipped entry with ψ out of the critic's gradient (the library default "
        "critic_trains_psi=False, as both state-based reference codes): the shipped entry until it set "
        "critic_trains_psi ([bench], 0.2.0; #13 part 4)",
    ),
    "diffrep_sac_loop2024": Label(
        "diffrep_sac",
        drop_keys=_PSI_ROUTING,
        overrides=REFERENCE_LOOP_2024,
        description="DiffRepSAC, the shipped entry with the 2024 reference code's SAC loop (warm-up 25K, initial "
        "temperature 0.1, target update every 2nd step) and ψ out of the critic's gradient: the shipped entry in 0.1.x "
        "(#13 part 4)",
    ),
    "sac_loop2024": Label(
        "sac",
        entry=sac_loop_entry,
        algorithm=RunIntervalSAC,
        description="SB3 SAC with the 2024 reference code's SAC loop (as diffrep_sac_loop2024), target updates counted "
        "over the run (RunIntervalSAC)",
    ),
    "diffrep_sac_frozen_psi": Label(
        "diffrep_sac",
        drop_keys=_PSI_ROUTING,
        overrides=dict(representation_updates=0),
        description="DiffRepSAC, the shipped entry with ψ frozen at its random initialisation: the critic is linear on "
        "random features of (s, a) (#13 part 4)",
    ),
    "sac": Label("sac", description="SB3 SAC, rl_zoo3's entry (-v4)"),
    "crossq": Label(
        "crossq",
        drop_policy_kwargs=("net_arch",),
        description="sb3-contrib CrossQ, rl_zoo3's entry without its net_arch: CrossQ's default critic (1024 wide)",
    ),
    "crossq_zoo": Label("crossq", description="sb3-contrib CrossQ, rl_zoo3's entry (2048-wide critic)"),
    "td3": Label("td3", description="SB3 TD3, rl_zoo3's entry (-v4)"),
    "diffrep_td3": Label("diffrep_td3", description="DiffRepTD3, the shipped entry (zoo_hyperparams/diffrep_td3.yml)"),
    "diffrep_crossq": Label(
        "diffrep_crossq",
        drop_policy_kwargs=("net_arch",),
        description="DiffRepCrossQ, the shipped entry without its net_arch: CrossQ's default critic (1024 wide), as the "
        "crossq label",
    ),
    "diffrep_crossq_pretrain5k": Label(
        "diffrep_crossq",
        drop_policy_kwargs=("net_arch",),
        overrides=dict(representation_pretrain_steps=5000, policy_kwargs=dict(net_arch=copy.deepcopy(DEFAULT_NET_ARCH))),
        description="as diffrep_crossq, ψ pre-trained by 5000 score-matching updates on the warm-up transitions (#15)",
    ),
    "diffrep_crossq_pretrain5k_rff32_int3": Label(
        "diffrep_crossq",
        drop_policy_kwargs=("net_arch",),
        overrides=dict(
            representation_pretrain_steps=5000,
            representation_interval=3,
            policy_kwargs=dict(net_arch=copy.deepcopy(DEFAULT_NET_ARCH), rff_dim=32),
        ),
        description="as diffrep_crossq_pretrain5k with 32 RFF features and ψ updated every 3rd gradient step: CrossQ's "
        "arithmetic per step (docs/perf-notes.md)",
    ),
}

#: The labels that run 20K steps (CrossQ's cost on a CPU) in the standard profile.
_STANDARD_20K = (
    "crossq",
    "diffrep_crossq",
    "diffrep_crossq_pretrain5k",
    "diffrep_crossq_pretrain5k_rff32_int3",
    "td3",
    "diffrep_td3",
)

#: The tasks of the POMDP profile: positions only (``MaskVelocityWrapper``), the shipped entries' 3-frame history.
POMDP_ENVS = ("HalfCheetah-MaskedVel-v5", "Hopper-MaskedVel-v5", "Walker2d-MaskedVel-v5", "Ant-MaskedVel-v5")

#: RecurrentPPO's settings in the POMDP profile over rl_zoo3's recurrent MuJoCo entry (``ppo_lstm.yml``,
#: ``HalfCheetahBulletEnv-v0``: 16 envs x 256 steps per rollout, minibatches of 128, 10 epochs): one training env,
#: as every label of the benchmark, with a rollout of 2048 steps (SB3 PPO's default) and the zoo's minibatch size,
#: so that each transition is reused as often as there (10 epochs) in minibatches of the same size.
PPO_LSTM_ROLLOUT: dict[str, Any] = dict(n_envs=1, n_steps=2048, batch_size=128)


def ppo_lstm_entry(env_id: str) -> dict[str, Any]:
    """
    sb3-contrib RecurrentPPO (``MlpLstmPolicy``) with rl_zoo3's recurrent MuJoCo settings: the zoo's
    ``ppo_lstm.yml`` entry for ``HalfCheetahBulletEnv-v0`` (shared by its PyBullet locomotion tasks: ``normalize``,
    gamma 0.99, GAE lambda 0.9, 10 epochs, learning rate 3e-4, clip range 0.2, an LSTM of 128 units for the actor
    and one for the critic on the observation, no hidden layers after it, ReLU, no orthogonal init) with
    :data:`PPO_LSTM_ROLLOUT`. The zoo has no Gymnasium MuJoCo entry for it.

    :param env_id: Gymnasium id (the entry is the same for every task)
    :return: The raw entry
    """
    entries = yaml.safe_load((Path(rl_zoo3.__file__).parent / "hyperparams" / "ppo_lstm.yml").read_text())
    return {**entries["HalfCheetahBulletEnv-v0"], **PPO_LSTM_ROLLOUT}


#: The labels of the POMDP profile (#25): the main grid, then the ablations of DiffRepSAC's history and target.
POMDP_LABELS: dict[str, Label] = {
    "diffrep_sac": Label("diffrep_sac", description="DiffRepSAC, the shipped zoo entry (3-frame history)"),
    "sac": Label("sac", description="SB3 SAC, rl_zoo3's entry (-v4) with the same 3-frame history"),
    "crossq": dataclasses.replace(
        STANDARD_LABELS["crossq"], description=STANDARD_LABELS["crossq"].description + ", the same 3-frame history"
    ),
    "ppo_lstm": Label(
        "ppo_lstm",
        entry=ppo_lstm_entry,
        algorithm=RecurrentPPO,
        task={"frame_stack": None},
        description="sb3-contrib RecurrentPPO (MlpLstmPolicy), rl_zoo3's recurrent MuJoCo settings with one env, "
        "rollouts of 2048 steps, minibatches of 128; no frame stack (its LSTM carries the history)",
    ),
    "diffrep_sac_history1": Label(
        "diffrep_sac", task={"frame_stack": None}, description="DiffRepSAC, the shipped entry without a history"
    ),
    "diffrep_sac_history5": Label(
        "diffrep_sac", task={"frame_stack": 5}, description="DiffRepSAC, the shipped entry with a 5-frame history"
    ),
    "diffrep_sac_diffuse_stack": Label(
        "diffrep_sac",
        overrides=dict(policy_kwargs=dict(stacked_frames=1)),
        description="DiffRepSAC, the shipped entry diffusing the whole stacked next observation (3 frames) instead of "
        "its newest frame",
    ),
    "diffrep_sac_critic_psi": Label(
        "diffrep_sac",
        overrides=dict(critic_trains_psi=True),
        description="DiffRepSAC, the shipped entry with the critic's TD gradient into ψ (critic_trains_psi=True, the "
        "fully observed entries' [bench] setting)",
    ),
    "diffrep_crossq": dataclasses.replace(
        STANDARD_LABELS["diffrep_crossq"], description=STANDARD_LABELS["diffrep_crossq"].description + ", 3-frame history"
    ),
}

PROFILES: dict[str, Profile] = {
    # Sized for a 2-core CPU (about an hour for diffrep_sac and sac; tqc/crossq add to it).
    "quick": Profile(
        envs={"Pendulum-v1": 8000, "InvertedPendulum-v5": 10_000, "Reacher-v5": 10_000, "HalfCheetah-v5": 20_000},
        **_SHORT_PROFILE,
    ),
    # State-based POMDPs: velocities hidden, the last 3 observations stacked (zoo_hyperparams, *-MaskedVel-v5), against
    # SAC, CrossQ and RecurrentPPO; the standard profile's protocol (docs/benchmarks.md, "POMDP profile").
    "pomdp": Profile(
        envs=dict.fromkeys(POMDP_ENVS, 50_000),
        seeds=3,
        eval_freq=5000,
        eval_episodes=10,
        window=10_000,
        labels=POMDP_LABELS,
        budgets={
            "crossq": dict.fromkeys(POMDP_ENVS, 20_000),
            "diffrep_crossq": dict.fromkeys(POMDP_ENVS, 20_000),
            "ppo_lstm": dict.fromkeys(POMDP_ENVS, 200_000),
        },
    ),
    # The paper's protocol on the Gymnasium v5 versions of its MBBL tasks (docs/guide/rl_zoo.md), DiffRepSAC with
    # the reference code's SAC loop and ψ out of the critic's gradient (the paper's runs).
    "paper": Profile(
        envs={
            env: 200_000
            for env in ["HalfCheetah-v5", "Reacher-v5", "Humanoid-v5", "SlimHumanoid-v5", "Ant-v5", "Hopper-v5", "Walker2d-v5"]
        },
        seeds=4,
        eval_freq=5000,
        eval_episodes=10,
        window=10_000,
        algo_overrides={"diffrep_sac": {**REFERENCE_LOOP_2024, "critic_trains_psi": False}},
    ),
    # The MuJoCo suite against SAC (zoo entry; both algorithms also with the 2024 reference loop) and CrossQ
    # (docs/benchmarks.md, "Standard profile").
    "standard": Profile(
        envs=dict.fromkeys(STANDARD_ENVS, 50_000),
        seeds=3,
        eval_freq=5000,
        eval_episodes=10,
        window=10_000,
        labels=STANDARD_LABELS,
        budgets={
            **{label: dict.fromkeys(STANDARD_ENVS, 20_000) for label in _STANDARD_20K},
            "crossq_zoo": {"HalfCheetah-v5": 20_000},
        },
    ),
}

#: Settings of a run without ``--profile``.
AD_HOC_PROFILE = Profile(envs={}, seeds=3, eval_freq=5000, eval_episodes=10, window=10_000)
