"""sb3-diffrep: Diffusion Spectral Representation (Diff-SR) for Stable-Baselines3."""

import os

from sb3_diffrep.diffrep_crossq import DiffRepCrossQ
from sb3_diffrep.diffrep_sac import DiffRepSAC
from sb3_diffrep.diffrep_td3 import DiffRepTD3

version_file = os.path.join(os.path.dirname(__file__), "version.txt")
with open(version_file) as file_handler:
    __version__ = file_handler.read().strip()

__all__ = ["DiffRepCrossQ", "DiffRepSAC", "DiffRepTD3", "__version__"]
