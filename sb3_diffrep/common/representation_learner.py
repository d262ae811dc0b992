"""
The representation side of every Diff-SR algorithm as one object the algorithm owns: the score-matching update of ψ
(paper Sec. 3.2; Algorithm 1, line 2), its noise schedule, its learning-rate schedule and the optional pre-training of
ψ on the warm-up transitions. It holds the policy's representation modules (ψ, the score head, the reward head and
their optimizer) and the diffusion target by reference; the algorithm decides when it runs and on which minibatches.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import torch as th
from stable_baselines3.common.type_aliases import ReplayBufferSamples, Schedule
from stable_baselines3.common.utils import FloatSchedule, update_learning_rate
from torch.nn import functional as F

from sb3_diffrep.common.buffers import one_step_transition
from sb3_diffrep.common.diffusion_targets import DiffusionTarget
from sb3_diffrep.common.losses import denoising_score_matching_loss
from sb3_diffrep.common.noise_schedules import NoiseSchedule
from sb3_diffrep.common.policies import DiffRepRepresentation
from sb3_diffrep.common.validation import check_positive

__all__ = ["LossSettings", "RepresentationLearner"]

#: ``sample(batch_size)``: a minibatch of the replay buffer (normalised as the algorithm's other updates see it).
Sampler = Callable[[int], ReplayBufferSamples]
#: ``check(name, value, step)``: the value if it may reach an optimizer, else an error naming the loss and the step.
LossCheck = Callable[[str, float, int], float]

_LOGGED = ("score_loss", "reward_loss", "psi_norm")


class LossSettings(Protocol):
    """
    The settings of the representation objective that are read at every update (the algorithm's attributes, so that
    setting one on a live model, e.g. ``model.reward_coef = 0.0``, takes effect at the next update, as SB3's own
    attributes do).
    """

    noise_scale: float
    score_target: str
    reward_coef: float


class RepresentationLearner:
    """
    Denoising score matching of the next state with the factorised score ``ψ(s,a)ᵀ ζ(s̃′, β)``, plus the optional
    reward-prediction loss on ψ, stepped by the representation's own optimizer.

    :param representation: ψ, the score head, the optional reward head and ``representation.optimizer`` (the policy's)
    :param diffusion_target: What the score head diffuses (the policy's: the next state, its newest frame, a latent)
    :param noise_schedule: Name of the noise schedule (:mod:`sb3_diffrep.common.noise_schedules`)
    :param n_noise_levels: Number of noise levels
    :param settings: Where ``noise_scale`` (σ of the perturbation noise), ``score_target`` (``"score"`` or
        ``"epsilon"``, :func:`~sb3_diffrep.common.losses.denoising_score_matching_loss`) and ``reward_coef`` (weight of
        the reward-prediction loss, used when the representation has a reward head) are read at every update: the
        algorithm
    :param representation_lr: Learning rate of the representation optimizer (float or schedule of the remaining
        progress)
    :param check: Applied to every logged value before the optimizer steps (the algorithm's finite check)
    :param device: Device of the noise schedule
    """

    def __init__(
        self,
        representation: DiffRepRepresentation,
        diffusion_target: DiffusionTarget,
        noise_schedule: str,
        n_noise_levels: int,
        settings: LossSettings,
        representation_lr: float | Schedule,
        check: LossCheck,
        device: th.device,
    ) -> None:
        self.representation, self.diffusion_target = representation, diffusion_target
        self.settings = settings
        self.schedule = NoiseSchedule(noise_schedule, n_noise_levels, settings.noise_scale, device=device)
        self.lr_schedule = FloatSchedule(representation_lr)
        self.check = check
        update_learning_rate(self.optimizer, self.lr_schedule(1.0))

    @property
    def optimizer(self) -> th.optim.Optimizer:
        """The optimizer of ψ, the score head and the reward head (``representation.optimizer``)."""
        return self.representation.optimizer

    def update_learning_rate(self, progress_remaining: float) -> float:
        """
        :param progress_remaining: The algorithm's remaining progress (1 at the start, 0 at the end)
        :return: The representation learning rate, now set in the optimizer
        """
        learning_rate = self.lr_schedule(progress_remaining)
        update_learning_rate(self.optimizer, learning_rate)
        return learning_rate

    def losses(self, replay_data: ReplayBufferSamples) -> dict[str, th.Tensor]:
        """
        The representation objective on one minibatch: denoising score matching of the next state with the factorised
        score ψ(s,a)ᵀζ(s̃′, β) (paper Sec. 3.2), plus the optional reward-prediction loss on ψ.

        :param replay_data: A minibatch
        :return: ``{"loss": total, "score_loss": ..., "reward_loss": ... (with a reward head), "psi_norm": ...}``
        """
        # σ, the score target and the reward weight as set now (σ also for the perturbation and model sampling).
        noise_scale = self.schedule.noise_scale = check_positive("noise_scale", self.settings.noise_scale)
        score_target, reward_coef = self.settings.score_target, self.settings.reward_coef
        next_observations, rewards = one_step_transition(replay_data)  # s′ and r of one step, also with n-step returns
        psi = self.representation.psi(replay_data.observations, replay_data.actions)
        next_state = self.diffusion_target(next_observations)
        levels = self.schedule.sample_levels(next_state.shape[0])
        noisy_next_state, noise, alpha_bar = self.schedule.perturb(next_state, levels)
        prediction = self.representation.score_head(psi, noisy_next_state, levels, alpha_bar)
        score_loss = denoising_score_matching_loss(prediction, noise, alpha_bar, noise_scale, score_target)
        losses = {"score_loss": score_loss, "loss": score_loss, "psi_norm": psi.detach().norm(dim=-1).mean()}
        if self.representation.reward_head is not None:
            # r ≈ R(ψ(s,a)), an RFF head of its own on the shared ψ: pushes the reward into what ψ encodes, so that the
            # critic's features can express it (the linear-MDP assumption r = θ_rᵀφ, with φ learned, not shared).
            reward_loss = F.mse_loss(self.representation.reward_head(psi), rewards)
            losses["reward_loss"] = reward_loss
            losses["loss"] = score_loss + reward_coef * reward_loss
        return losses

    def update(self, replay_data: ReplayBufferSamples, step: int) -> dict[str, float]:
        """
        One step of the representation optimizer on the objective of ``replay_data``.

        :param replay_data: A minibatch
        :param step: Gradient step of the run (-1: pre-training), for error messages
        :return: The logged values (``score_loss``, ``reward_loss`` with a reward head, ``psi_norm``), checked
        """
        losses = self.losses(replay_data)
        values = {key: self.check(key, losses[key].item(), step) for key in _LOGGED if key in losses}
        self.optimizer.zero_grad()
        losses["loss"].backward()
        self.optimizer.step()
        return values

    def step(
        self, sample: Sampler, batch_size: int, updates: int, logs: dict[str, list[float]], step: int
    ) -> ReplayBufferSamples:
        """
        ``updates`` representation updates, each on a fresh minibatch.

        :param sample: Draws a minibatch
        :param batch_size: Minibatch size
        :param updates: Number of updates (0: none)
        :param logs: Where to append the logged values
        :param step: Gradient step of the run, for error messages
        :return: The last minibatch (a fresh one when ``updates`` is 0), for the actor-critic updates, as in the 2024 code
        """
        replay_data = None
        for _ in range(updates):
            replay_data = sample(batch_size)
            for key, value in self.update(replay_data, step).items():
                logs[key].append(value)
        return sample(batch_size) if replay_data is None else replay_data

    def pretrain(self, sample: Sampler, batch_size: int, updates: int, logs: dict[str, list[float]]) -> None:
        """
        ``updates`` score-matching updates, each on a fresh minibatch, logged as ``pretrain_<key>``.

        :param sample: Draws a minibatch
        :param batch_size: Minibatch size
        :param updates: Number of updates
        :param logs: Where to append the losses (``pretrain_score_loss``, ``pretrain_reward_loss``)
        """
        for _ in range(updates):
            values = self.update(sample(batch_size), -1)
            for key in ("score_loss", "reward_loss"):
                if key in values:
                    logs[f"pretrain_{key}"].append(values[key])
