"""
The one table of algorithms by name: the Diff-SR algorithms of this package (the zoo's and ``diagnose``'s ``--algo``,
each with its shipped ``sb3_diffrep/zoo_hyperparams/<name>.yml``) and the SB3 / sb3-contrib off-policy baselines the benchmark
trains under rl_zoo3's names (with rl_zoo3's YAML entries).
"""

from __future__ import annotations

from sb3_contrib import TQC, CrossQ
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

from sb3_diffrep.common.algorithm import DiffRepAlgorithm
from sb3_diffrep.diffrep_crossq import DiffRepCrossQ
from sb3_diffrep.diffrep_sac import DiffRepSAC
from sb3_diffrep.diffrep_td3 import DiffRepTD3

__all__ = ["ALGORITHMS", "BASELINES", "DIFFREP_ALGORITHMS"]

#: The Diff-SR algorithms, by the name of their shipped YAML.
DIFFREP_ALGORITHMS: dict[str, type[DiffRepAlgorithm]] = {
    "diffrep_sac": DiffRepSAC,
    "diffrep_crossq": DiffRepCrossQ,
    "diffrep_td3": DiffRepTD3,
}
#: The baselines, by the name of their rl_zoo3 YAML.
BASELINES: dict[str, type[OffPolicyAlgorithm]] = {"sac": SAC, "tqc": TQC, "crossq": CrossQ, "td3": TD3}
#: Every algorithm the benchmark can train by name.
ALGORITHMS: dict[str, type[OffPolicyAlgorithm]] = {**DIFFREP_ALGORITHMS, **BASELINES}
