"""
The representation side of a Diff-SR algorithm, shared by ``DiffRepSAC`` and ``DiffRepCrossQ``: the score-matching
update of ψ (paper Algorithm 1, line 2), its learning-rate schedule, the optional pre-training of ψ on the warm-up
transitions, the checks that a value about to reach the replay buffer or an optimizer is finite, and sampling the
learned one-step model for inspection (``sample_next_observations``).

:class:`RepresentationLearning` is a mixin for an SB3 off-policy algorithm (``class DiffRepSAC(RepresentationLearning,
SAC)``); it relies on what SB3's algorithm holds (``replay_buffer``, ``policy``, ``num_timesteps``, ...) and on the
attributes its docstring lists.
"""

from __future__ import annotations

import io
import math
import pathlib
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import maybe_make_env
from stable_baselines3.common.buffers import NStepReplayBuffer, ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.type_aliases import GymEnv, PyTorchObs, ReplayBufferSamples
from stable_baselines3.common.utils import FloatSchedule, update_learning_rate
from stable_baselines3.common.vec_env import VecFrameStack, unwrap_vec_wrapper
from torch.nn import functional as F

from sb3_diffrep.common import model_sampling
from sb3_diffrep.common.losses import denoising_score_matching_loss
from sb3_diffrep.common.noise_schedules import NoiseSchedule

__all__ = ["FiniteCheckingBuffer", "RepresentationLearning", "check_pretrain_steps", "frozen"]

SelfRepresentationLearning = TypeVar("SelfRepresentationLearning", bound="RepresentationLearning")


@contextmanager
def frozen(modules: list[th.nn.Module]) -> Iterator[None]:
    """
    Switch off ``requires_grad`` of the trainable parameters of ``modules`` inside the block (no gradient is computed
    for them), and switch it back on afterwards for those parameters only.
    """
    parameters = [param for module in modules for param in module.parameters() if param.requires_grad]
    for param in parameters:
        param.requires_grad_(False)
    try:
        yield
    finally:
        for param in parameters:
            param.requires_grad_(True)


def check_pretrain_steps(value: Any) -> int:
    """:return: ``value`` as an int if it is an int ``>= 0``; raise a ``ValueError`` naming the parameter otherwise"""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
        raise ValueError(f"representation_pretrain_steps must be an int >= 0 (0: no pre-training), got {value!r}")
    return int(value)


class FiniteCheckingBuffer:
    """
    Stands in for the replay buffer in SB3's ``_store_transition``: checks that what ``add`` is about to store
    (observation, next observation — the terminal observation for an episode that ended — and reward, all
    un-normalised as stored) is finite, then forwards the call.

    :param buffer: The replay buffer
    :param model: The model, for the env step in the error message
    """

    def __init__(self, buffer: ReplayBuffer, model: Any) -> None:
        self.buffer, self.model = buffer, model

    def add(self, obs: Any, next_obs: Any, action: np.ndarray, reward: np.ndarray, done: np.ndarray, infos: Any) -> None:
        observations = [("observation", obs), ("next observation", next_obs)]
        for name, values in [*observations, ("reward", reward)]:
            for key, array in values.items() if isinstance(values, dict) else [(None, values)]:
                self._check(name if key is None else f"{name}[{key!r}]", np.asarray(array), done)
        self.buffer.add(obs, next_obs, action, reward, done, infos)

    def _check(self, name: str, values: np.ndarray, done: np.ndarray) -> None:
        finite = np.isfinite(values)
        if finite.all():
            return
        env_indices = np.flatnonzero(~finite.reshape(finite.shape[0], -1).all(axis=1)).tolist()
        ended = name.startswith("next") and bool(np.asarray(done)[env_indices].any())
        terminal = " (the episode ended: infos[i]['terminal_observation'])" if ended else ""
        raise ValueError(
            f"Non-finite {name}{terminal} from the environment at env step {self.model.num_timesteps} (env index "
            f"{env_indices}): {values[env_indices[0]]!r}; it was not stored in the replay buffer. Pass "
            f"check_finite=False to store it anyway"
        )


class RepresentationLearning:
    """
    Mixin of a Diff-SR off-policy algorithm: the representation's updates and checks. Put it before the SB3 algorithm
    in the bases. The algorithm sets the Diff-SR settings as attributes (``feature_updates``,
    ``representation_interval``, ``representation_lr``, ``noise_schedule``, ``n_noise_levels``, ``noise_scale``,
    ``score_target``, ``reward_coef``, ``exploration_epsilon``, ``check_finite`` and
    ``representation_pretrain_steps``), and its policy holds ``representation`` (ψ, the score head, the reward head
    and their optimizer) and ``diffusion_target``.
    """

    # Provided by SB3's OffPolicyAlgorithm and the algorithm (declared for the reader and mypy).
    policy: Any
    representation: Any
    replay_buffer: ReplayBuffer | None
    policy_kwargs: dict[str, Any]
    env: Any
    observation_space: spaces.Space
    action_space: spaces.Space
    device: th.device
    num_timesteps: int
    n_steps: int
    _n_updates: int
    _current_progress_remaining: float
    _vec_normalize_env: Any
    actor: Any
    feature_updates: int
    representation_interval: int
    representation_lr: Any
    noise_schedule: str
    n_noise_levels: int
    noise_scale: float
    score_target: str
    reward_coef: float
    exploration_epsilon: float
    representation_pretrain_steps: int
    check_finite: bool
    diffusion_schedule: NoiseSchedule

    def _detect_frame_stack(self) -> None:
        """
        With vector observations stacked by ``VecFrameStack`` (the zoo's ``frame_stack``), diffuse only the newest
        frame of the next observation: set ``policy_kwargs["stacked_frames"]`` to the stack size unless given.
        Call before the policy is built.
        """
        if self.env is None or "stacked_frames" in self.policy_kwargs:
            return
        frame_stack = unwrap_vec_wrapper(self.env, VecFrameStack)
        space = self.observation_space
        vector = isinstance(space, spaces.Dict) or (isinstance(space, spaces.Box) and len(space.shape) == 1)
        if isinstance(frame_stack, VecFrameStack) and vector:
            self.policy_kwargs["stacked_frames"] = frame_stack.stacked_obs.n_stack

    def _setup_representation_learning(self) -> None:
        """After the policy is built: refuse n-step buffers, build the noise schedule, set the representation lr."""
        if isinstance(self.replay_buffer, NStepReplayBuffer):
            raise ValueError(
                f"{type(self).__name__} does not support n-step returns (n_steps={self.n_steps}, "
                f"{type(self.replay_buffer).__name__}): SB3's n-step buffer returns s_(t+n) as the next observation and "
                f"the n-step return as the reward, so the score model would learn P(s_(t+n)|s, a) and the reward head "
                f"n-step returns. Use n_steps=1"
            )
        self.diffusion_schedule = NoiseSchedule(self.noise_schedule, self.n_noise_levels, self.noise_scale, device=self.device)
        self.representation_lr_schedule = FloatSchedule(self.representation_lr)
        update_learning_rate(self.representation.optimizer, self.representation_lr_schedule(1.0))

    def _update_representation_learning_rate(self) -> float:
        """Set the representation optimizer's learning rate from its schedule; :return: the rate"""
        representation_lr = self.representation_lr_schedule(self._current_progress_remaining)
        update_learning_rate(self.representation.optimizer, representation_lr)
        return representation_lr

    def _pretrain_representation(self, batch_size: int, logs: dict[str, list[float]]) -> None:
        """
        At the model's first gradient step (``_n_updates == 0``, saved with the model, so that a loaded or resumed
        model does not pre-train again): ``representation_pretrain_steps`` score-matching updates of ψ, each on a
        fresh minibatch of the replay buffer, which then holds the warm-up (``learning_starts``) transitions.

        :param batch_size: Minibatch size
        :param logs: Where to append the losses (``pretrain_score_loss``, ``pretrain_reward_loss``)
        """
        if self._n_updates != 0:
            return
        for _ in range(self.representation_pretrain_steps):
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            losses = self._representation_update(replay_data, -1)
            for key in ("score_loss", "reward_loss"):
                if key in losses:
                    logs[f"pretrain_{key}"].append(losses[key])

    def _representation_step(self, batch_size: int, logs: dict[str, list[float]], step: int) -> ReplayBufferSamples:
        """
        ``feature_updates`` score-matching updates of ψ, ζ (and the reward head), each on a fresh minibatch, at every
        ``representation_interval``-th gradient step of the run (none at the others).

        :param batch_size: Minibatch size
        :param logs: Where to append the losses
        :param step: Gradient step (over the run, from 0), for the interval and error messages
        :return: The last minibatch (a fresh one when no update ran), for the actor-critic updates, as in the 2024 code
        """
        replay_data = None
        updates = self.feature_updates if step % self.representation_interval == 0 else 0
        for _ in range(updates):
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            for key, value in self._representation_update(replay_data, step).items():
                logs[key].append(value)
        if replay_data is None:
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
        return replay_data

    def _representation_update(self, replay_data: ReplayBufferSamples, step: int) -> dict[str, float]:
        """
        One step of the representation optimizer on the representation objective of ``replay_data``.

        :param replay_data: A minibatch
        :param step: Gradient step (over the run; -1: pre-training), for error messages
        :return: The logged values (``score_loss``, ``reward_loss`` if enabled, ``psi_norm``), checked to be finite
        """
        losses = self._representation_losses(replay_data)
        values = {
            key: self._check_loss(key, losses[key].item(), step)
            for key in ("score_loss", "reward_loss", "psi_norm")
            if key in losses
        }
        self.representation.optimizer.zero_grad()
        losses["loss"].backward()
        self.representation.optimizer.step()
        return values

    def _representation_losses(self, replay_data: ReplayBufferSamples) -> dict[str, th.Tensor]:
        """
        Representation objective on one minibatch: denoising score matching of the next state with the factorised
        score ψ(s,a)ᵀζ(s̃′, β) (paper Sec. 3.2), plus the optional reward-prediction loss on ψ.

        :param replay_data: A minibatch
        :return: ``{"loss": total, "score_loss": ..., "reward_loss": ... (if enabled), "psi_norm": ...}``
        """
        psi = self.representation.psi(replay_data.observations, replay_data.actions)
        next_state = self.policy.diffusion_target(replay_data.next_observations)
        levels = self.diffusion_schedule.sample_levels(next_state.shape[0])
        noisy_next_state, noise, alpha_bar = self.diffusion_schedule.perturb(next_state, levels)
        prediction = self.representation.score_head(psi, noisy_next_state, levels, alpha_bar)
        score_loss = denoising_score_matching_loss(prediction, noise, alpha_bar, self.noise_scale, self.score_target)
        losses = {"score_loss": score_loss, "loss": score_loss, "psi_norm": psi.detach().norm(dim=-1).mean()}
        if self.representation.reward_head is not None:
            # r ≈ R(ψ(s,a)), an RFF head of its own on the shared ψ: pushes the reward into what ψ encodes, so that the
            # critic's features can express it (the linear-MDP assumption r = θ_rᵀφ, with φ learned, not shared).
            reward_loss = F.mse_loss(self.representation.reward_head(psi), replay_data.rewards)
            losses["reward_loss"] = reward_loss
            losses["loss"] = score_loss + self.reward_coef * reward_loss
        return losses

    def _sample_action(
        self, learning_starts: int, action_noise: ActionNoise | None = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        """SB3's action sampling, plus ``exploration_epsilon``-greedy uniform actions after ``learning_starts``."""
        action, buffer_action = super()._sample_action(learning_starts, action_noise, n_envs)  # type: ignore[misc]
        if self.exploration_epsilon > 0 and self.num_timesteps >= learning_starts:
            explore = self.action_space.np_random.random(n_envs) < self.exploration_epsilon
            if explore.any():
                random_action = np.array([self.action_space.sample() for _ in range(int(explore.sum()))])
                buffer_action = buffer_action.copy()
                buffer_action[explore] = self.policy.scale_action(random_action)
                action = self.policy.unscale_action(buffer_action)
        return action, buffer_action

    def _store_transition(
        self,
        replay_buffer: ReplayBuffer,
        buffer_action: np.ndarray,
        new_obs: np.ndarray | dict[str, np.ndarray],
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        """SB3's transition storage; with ``check_finite``, what the buffer would store is checked first."""
        if self.check_finite:
            replay_buffer = FiniteCheckingBuffer(replay_buffer, self)  # type: ignore[assignment]
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)  # type: ignore[misc]

    def _check_loss(self, name: str, value: float, step: int) -> float:
        """Raise if a loss is not finite (when ``check_finite``); return it unchanged otherwise."""
        if self.check_finite and not math.isfinite(value):
            where = "in the representation pre-training" if step < 0 else f"at gradient step {step}"
            raise ValueError(
                f"Non-finite {name} ({value}) {where} (env step {self.num_timesteps}); no optimizer was "
                f"stepped with it. Check the observations and rewards (e.g. with VecNormalize or VecCheckNan), or lower "
                f"the learning rates"
            )
        return value

    def _actor_action_log_prob(self, observations: PyTorchObs, step: int) -> tuple[th.Tensor, th.Tensor]:
        """``actor.action_log_prob``, turning torch's distribution-argument error into one that names the step."""
        try:
            return self.actor.action_log_prob(observations)
        except ValueError as error:
            if not self.check_finite:
                raise
            raise ValueError(
                f"Non-finite actor output (the Gaussian's mean or std) at gradient step {step} (env step "
                f"{self.num_timesteps}); the actor's parameters have diverged"
            ) from error

    # s′ ~ P(·|s, a) from the learned score, for inspection (the model is the method's ``self``).
    sample_next_observations = model_sampling.sample_next_observations

    @classmethod
    def load(  # type: ignore[misc]
        cls: type[SelfRepresentationLearning],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | str | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> SelfRepresentationLearning:
        """
        SB3's ``load``, also accepting an env id for ``env`` (made as the constructor makes it).

        :param path: Path (or file object) of the saved model
        :param env: The environment to attach: a Gym env, a VecEnv, an env id or None
        :param device: Device to load the networks on
        :param custom_objects: Objects to replace on load (see SB3)
        :param print_system_info: Print the system info of the saving and the loading machine
        :param force_reset: Reset the env before the next ``learn``
        :param kwargs: Attributes to override on load
        :return: The model
        """
        if isinstance(env, str):
            env = maybe_make_env(env, verbose=0)
        return super().load(  # type: ignore[misc]
            path,
            env=env,
            device=device,
            custom_objects=custom_objects,
            print_system_info=print_system_info,
            force_reset=force_reset,
            **kwargs,
        )
