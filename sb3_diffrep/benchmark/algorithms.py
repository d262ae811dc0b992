"""The algorithms the benchmark can train, by the name of their zoo YAML."""

from __future__ import annotations

from sb3_contrib import TQC, CrossQ
from stable_baselines3 import SAC
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

from sb3_diffrep.diffrep_sac import DiffRepSAC

#: Algorithm name (``diffrep_sac``: our shipped YAML; the others: rl_zoo3's ``<name>.yml``) → class.
ALGORITHMS: dict[str, type[OffPolicyAlgorithm]] = {"diffrep_sac": DiffRepSAC, "sac": SAC, "tqc": TQC, "crossq": CrossQ}
