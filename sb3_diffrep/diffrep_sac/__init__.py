from sb3_diffrep.diffrep_sac.diffrep_sac import DiffRepSAC
from sb3_diffrep.diffrep_sac.policies import DiffRepSACPolicy, MlpPolicy
from sb3_diffrep.diffrep_sac.variants import REFERENCE_SAC_KWARGS, VARIANTS

__all__ = ["REFERENCE_SAC_KWARGS", "VARIANTS", "DiffRepSAC", "DiffRepSACPolicy", "MlpPolicy"]
