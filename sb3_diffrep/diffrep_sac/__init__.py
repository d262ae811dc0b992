from sb3_diffrep.diffrep_sac.diffrep_sac import DiffRepSAC
from sb3_diffrep.diffrep_sac.policies import (
    CnnPolicy,
    DiffRepCnnPolicy,
    DiffRepMultiInputPolicy,
    DiffRepSACPolicy,
    MlpPolicy,
    MultiInputPolicy,
)
from sb3_diffrep.common.variants import REFERENCE_SAC_KWARGS, VARIANTS

__all__ = [
    "REFERENCE_SAC_KWARGS",
    "VARIANTS",
    "CnnPolicy",
    "DiffRepCnnPolicy",
    "DiffRepMultiInputPolicy",
    "DiffRepSAC",
    "DiffRepSACPolicy",
    "MlpPolicy",
    "MultiInputPolicy",
]
