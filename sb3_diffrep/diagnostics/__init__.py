"""
Diagnostics of a learned Diff-SR representation (issue #12): linear probes of Q and r on the critic's frozen
features (:mod:`~sb3_diffrep.diagnostics.probe`), the rebuttal's FrozenLake table
(:mod:`~sb3_diffrep.diagnostics.frozenlake`), the one-step model's quality on held-out transitions
(:mod:`~sb3_diffrep.diagnostics.model_quality`) and a callback logging them during training
(:mod:`~sb3_diffrep.diagnostics.callback`).
"""

from sb3_diffrep.diagnostics.callback import RepresentationDiagnosticsCallback
from sb3_diffrep.diagnostics.frozenlake import FrozenLakeTable, format_frozenlake_table, frozenlake_table
from sb3_diffrep.diagnostics.model_quality import LinearBaselines, ModelQuality, model_quality, per_dimension_r2
from sb3_diffrep.diagnostics.probe import (
    DEFAULT_EPSILONS,
    ProbeResult,
    critic_features,
    monte_carlo_q,
    q_expressiveness_probe,
    restore_env,
    snapshot_env,
)
from sb3_diffrep.diagnostics.regression import RandomFeatureMap, RidgeFit, relative_residual, ridge_fit, ridge_probe

__all__ = [
    "DEFAULT_EPSILONS",
    "FrozenLakeTable",
    "LinearBaselines",
    "ModelQuality",
    "ProbeResult",
    "RandomFeatureMap",
    "RepresentationDiagnosticsCallback",
    "RidgeFit",
    "critic_features",
    "format_frozenlake_table",
    "frozenlake_table",
    "model_quality",
    "monte_carlo_q",
    "per_dimension_r2",
    "q_expressiveness_probe",
    "relative_residual",
    "restore_env",
    "ridge_fit",
    "ridge_probe",
    "snapshot_env",
]
