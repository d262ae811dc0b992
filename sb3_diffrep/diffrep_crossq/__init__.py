from sb3_diffrep.diffrep_crossq.diffrep_crossq import DiffRepCrossQ
from sb3_diffrep.diffrep_crossq.policies import DiffRepCrossQCritic, DiffRepCrossQPolicy, MlpPolicy

__all__ = ["DiffRepCrossQ", "DiffRepCrossQCritic", "DiffRepCrossQPolicy", "MlpPolicy"]
