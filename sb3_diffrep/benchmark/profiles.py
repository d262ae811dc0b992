"""Named benchmark configurations: tasks and their budgets, seeds and the evaluation protocol."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

from sb3_diffrep.benchmark.algorithms import ALGORITHMS
from sb3_diffrep.benchmark.config import zoo_entry


@dataclasses.dataclass(frozen=True)
class Label:
    """
    What the runs of a label train.

    :param algo: Algorithm name: its YAML (our shipped one for ``diffrep_sac``, rl_zoo3's ``<algo>.yml`` otherwise,
        see :func:`~sb3_diffrep.benchmark.config.zoo_entry`) and, unless ``algorithm`` is given, its class
    :param entry: A function of the env id giving the raw YAML entry, instead of ``zoo_entry(algo, env_id)``
        (a module-level function, so that the label can be sent to worker processes)
    :param algorithm: The class, instead of ``ALGORITHMS[algo]``
    :param overrides: Constructor arguments over the preprocessed entry (see
        :func:`~sb3_diffrep.benchmark.config.merge_kwargs`)
    :param description: What the label is, for the docs and the summary
    """

    algo: str
    entry: Callable[[str], dict[str, Any]] | None = None
    algorithm: type[OffPolicyAlgorithm] | None = None
    overrides: dict[str, Any] = dataclasses.field(default_factory=dict, hash=False)
    description: str = ""

    def raw_entry(self, env_id: str) -> dict[str, Any]:
        """:return: The label's YAML entry for the task, not preprocessed"""
        return self.entry(env_id) if self.entry is not None else zoo_entry(self.algo, env_id)

    @property
    def algorithm_class(self) -> type[OffPolicyAlgorithm]:
        """The class trained."""
        return self.algorithm or ALGORITHMS[self.algo]


@dataclasses.dataclass
class Profile:
    """
    A named benchmark configuration.

    :param envs: Gymnasium id → env steps per run
    :param seeds: Number of seeds (0 .. K-1)
    :param eval_freq: Env steps between evaluations
    :param eval_episodes: Deterministic episodes per evaluation
    :param window: Env steps of the final window of the paper's statistic
    :param algos: Algorithms run when ``--algos`` is not given
    """

    envs: dict[str, int]
    seeds: int
    eval_freq: int
    eval_episodes: int
    window: int
    algos: tuple[str, ...] = ("diffrep_sac", "sac", "tqc", "crossq")


#: Seeds and evaluation of the CPU-sized profiles.
_SHORT_PROFILE: dict[str, Any] = dict(seeds=3, eval_freq=2000, eval_episodes=5, window=4000, algos=("diffrep_sac", "sac"))

PROFILES: dict[str, Profile] = {
    # Sized for a 2-core CPU (about an hour for diffrep_sac and sac; tqc/crossq add to it).
    "quick": Profile(
        envs={"Pendulum-v1": 8000, "InvertedPendulum-v5": 10_000, "Reacher-v5": 10_000, "HalfCheetah-v5": 20_000},
        **_SHORT_PROFILE,
    ),
    # State-based POMDPs: velocities hidden, the last 3 observations stacked (zoo_hyperparams, *-MaskedVel-v5).
    "pomdp": Profile(envs={"HalfCheetah-MaskedVel-v5": 20_000, "Hopper-MaskedVel-v5": 20_000}, **_SHORT_PROFILE),
    # The paper's protocol on the Gymnasium v5 versions of its MBBL tasks (README, "With the RL zoo").
    "paper": Profile(
        envs={
            env: 200_000
            for env in ["HalfCheetah-v5", "Reacher-v5", "Humanoid-v5", "SlimHumanoid-v5", "Ant-v5", "Hopper-v5", "Walker2d-v5"]
        },
        seeds=4,
        eval_freq=5000,
        eval_episodes=10,
        window=10_000,
    ),
}

#: Settings of a run without ``--profile``.
AD_HOC_PROFILE = Profile(envs={}, seeds=3, eval_freq=5000, eval_episodes=10, window=10_000)
