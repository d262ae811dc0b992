from sb3_diffrep.diffrep_td3.diffrep_td3 import DiffRepTD3
from sb3_diffrep.diffrep_td3.policies import (
    CnnPolicy,
    DiffRepTD3CnnPolicy,
    DiffRepTD3MultiInputPolicy,
    DiffRepTD3Policy,
    MlpPolicy,
    MultiInputPolicy,
)

__all__ = [
    "CnnPolicy",
    "DiffRepTD3",
    "DiffRepTD3CnnPolicy",
    "DiffRepTD3MultiInputPolicy",
    "DiffRepTD3Policy",
    "MlpPolicy",
    "MultiInputPolicy",
]
