"""Reusable Diff-SR pieces: noise schedules, score heads, losses, RFF heads, the UCB bonus and samplers (torch only)."""

from sb3_diffrep.common.bonus import EllipticalBonus
from sb3_diffrep.common.diffusion_targets import (
    DictStateTarget,
    DiffusionTarget,
    LatentTarget,
    StateTarget,
    make_diffusion_target,
)
from sb3_diffrep.common.losses import denoising_score_matching_loss, orthonormality_regularizer, score_from_prediction
from sb3_diffrep.common.noise_schedules import NOISE_SCHEDULES, NoiseSchedule, make_alpha_bar
from sb3_diffrep.common.rff import PreNormRFFHead, RandomFourierFeatures, RFFHead
from sb3_diffrep.common.sampling import ancestral_sample, annealed_langevin_sample, gaussian_mixture_score_fn
from sb3_diffrep.common.score_heads import BilinearScoreHead, EnergyScoreHead, NoiseEmbedding, ScoreHead, make_score_head

__all__ = [
    "NOISE_SCHEDULES",
    "BilinearScoreHead",
    "DictStateTarget",
    "DiffusionTarget",
    "EllipticalBonus",
    "EnergyScoreHead",
    "LatentTarget",
    "NoiseEmbedding",
    "NoiseSchedule",
    "PreNormRFFHead",
    "RFFHead",
    "RandomFourierFeatures",
    "ScoreHead",
    "StateTarget",
    "ancestral_sample",
    "annealed_langevin_sample",
    "denoising_score_matching_loss",
    "gaussian_mixture_score_fn",
    "make_alpha_bar",
    "make_diffusion_target",
    "make_score_head",
    "orthonormality_regularizer",
    "score_from_prediction",
]
