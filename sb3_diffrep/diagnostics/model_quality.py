"""
Quality of the learned one-step model ``s′ ~ P(·|s, a)`` of a :class:`~sb3_diffrep.DiffRepSAC`,
:class:`~sb3_diffrep.DiffRepCrossQ` or :class:`~sb3_diffrep.DiffRepTD3` (issue #12, part 2), on **held-out**
transitions: fresh rollouts of the trained policy in a separate env instance, never the replay buffer.

One step. For each held-out ``(s, a, s′)``, ``n_samples`` draws of the model's ``sample_next_observations``
(:func:`~sb3_diffrep.common.model_sampling.sample_next_observations`) give the sample
mean (scored by the per-dimension R² against the true ``s′``) and the central 50 % and 90 % sample
intervals per dimension (scored by their coverage: the share of true ``s′`` inside; a calibrated model covers 0.5 and
0.9). Two baselines are fitted on the **training** transitions (the replay buffer's):

* ``identity``: ``s′ = s``;
* ``linear``: least squares ``s′ ≈ A [s; a] + b`` (:func:`~sb3_diffrep.diagnostics.regression.ridge_fit`, λ = 0), with
  ``a`` scaled to ``[−1, 1]`` as stored.

The baselines are point predictors: their intervals are **Gaussian**, ``ŝ′ ± z_q · σ_res`` per dimension, with
``σ_res`` the std of their residuals on the training transitions (``z_q`` the standard normal's quantile).

Multi-step. From the first state of held-out segments of ``rollout_steps`` policy steps, the model is rolled out open
loop with the **logged actions**, feeding the **sample mean** back in (``n_samples`` draws per step); the error per
step is the RMSE over segments and dimensions of ``(ŝ_t − s_t) / std(s′)``, with ``std(s′)`` the per-dimension std of
the training transitions' ``s′``. The linear and identity baselines are rolled out the same way.
"""

from __future__ import annotations

import dataclasses
from statistics import NormalDist
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_diffrep.diagnostics.regression import ridge_fit

__all__ = [
    "COVERAGE_LEVELS",
    "LinearBaselines",
    "ModelQuality",
    "buffer_transitions",
    "check_model_and_env",
    "collect_segments",
    "gaussian_coverage",
    "model_quality",
    "per_dimension_r2",
    "sample_coverage",
]

#: Central interval probabilities whose coverage is measured.
COVERAGE_LEVELS = (0.5, 0.9)
METHODS = ("model", "identity", "linear")


def per_dimension_r2(targets: np.ndarray, predictions: np.ndarray) -> np.ndarray:
    """
    :param targets: True values, shape ``(n, S)``
    :param predictions: Predictions, shape ``(n, S)``
    :return: ``1 − Σ(y − ŷ)² / Σ(y − ȳ)²`` per column, shape ``(S,)`` (a constant column: 1 if predicted exactly, −inf
        otherwise)
    """
    targets, predictions = np.asarray(targets, np.float64), np.asarray(predictions, np.float64)
    if targets.shape != predictions.shape or targets.ndim != 2:
        raise ValueError(
            f"Expected targets and predictions of the same shape (n, S), got {targets.shape}, {predictions.shape}"
        )
    total = ((targets - targets.mean(0)) ** 2).sum(0)
    residual = ((targets - predictions) ** 2).sum(0)
    with np.errstate(divide="ignore", invalid="ignore"):
        r2 = 1.0 - residual / total
    return np.where(total > 0, r2, np.where(residual == 0, 1.0, -np.inf))


def sample_coverage(targets: np.ndarray, samples: np.ndarray, level: float) -> np.ndarray:
    """
    :param targets: True values, shape ``(n, S)``
    :param samples: Model samples, shape ``(n, n_samples, S)``
    :param level: Probability of the central interval, in ``(0, 1)``
    :return: Share of rows whose target lies in the central ``level`` interval of the samples (empirical quantiles
        ``(1 ∓ level)/2``, ends included), per column, shape ``(S,)``
    """
    if not 0 < level < 1:
        raise ValueError(f"level must be in (0, 1), got {level!r}")
    targets, samples = np.asarray(targets, np.float64), np.asarray(samples, np.float64)
    if samples.ndim != 3 or samples.shape[0] != targets.shape[0] or samples.shape[2:] != targets.shape[1:]:
        raise ValueError(f"Expected samples of shape (n, n_samples, S) for targets {targets.shape}, got {samples.shape}")
    low, high = np.quantile(samples, [(1 - level) / 2, (1 + level) / 2], axis=1)
    return ((targets >= low) & (targets <= high)).mean(0)


def gaussian_coverage(targets: np.ndarray, predictions: np.ndarray, std: np.ndarray, level: float) -> np.ndarray:
    """
    :param targets: True values, shape ``(n, S)``
    :param predictions: Point predictions, shape ``(n, S)``
    :param std: Residual std per column, shape ``(S,)``
    :param level: Probability of the central interval ``ŷ ± z · std``, ``z`` the normal quantile of ``(1 + level)/2``
    :return: Share of rows inside, per column, shape ``(S,)``
    """
    if not 0 < level < 1:
        raise ValueError(f"level must be in (0, 1), got {level!r}")
    z = NormalDist().inv_cdf((1 + level) / 2)
    return (np.abs(np.asarray(targets) - np.asarray(predictions)) <= z * np.asarray(std)).mean(0)


@dataclasses.dataclass
class LinearBaselines:
    """
    The point baselines fitted on training transitions: ``identity`` (``s′ = s``) and ``linear`` (``s′ ≈ A[s; a] + b``).

    :param coef: ``A``ᵀ, shape ``(S + dim(A), S)``
    :param intercept: ``b``, shape ``(S,)``
    :param residual_std: Residual std per dimension on the training transitions, per baseline
    :param next_std: Per-dimension std of the training ``s′`` (the unit of the rollout error)
    """

    coef: np.ndarray
    intercept: np.ndarray
    residual_std: dict[str, np.ndarray]
    next_std: np.ndarray

    @classmethod
    def fit(cls, observations: np.ndarray, actions: np.ndarray, next_observations: np.ndarray) -> LinearBaselines:
        """
        :param observations: ``s``, shape ``(n, S)``
        :param actions: ``a`` scaled to ``[−1, 1]``, shape ``(n, dim(A))``
        :param next_observations: ``s′``, shape ``(n, S)``
        :return: The fitted baselines
        """
        inputs = np.concatenate([observations, actions], axis=1).astype(np.float64)
        fits = [ridge_fit(inputs, next_observations[:, i], 0.0) for i in range(next_observations.shape[1])]
        baselines = cls(
            np.stack([coef for coef, _ in fits], axis=1), np.array([c for _, c in fits]), {}, next_observations.std(0)
        )
        for name in ("identity", "linear"):
            baselines.residual_std[name] = (baselines.predict(name, observations, actions) - next_observations).std(0)
        return baselines

    def predict(self, name: str, observations: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """
        :param name: ``"identity"`` or ``"linear"``
        :param observations: ``s``, shape ``(n, S)``
        :param actions: ``a`` scaled to ``[−1, 1]``, shape ``(n, dim(A))``
        :return: ``ŝ′``, shape ``(n, S)``
        """
        if name == "identity":
            return np.asarray(observations, np.float64)
        return np.concatenate([observations, actions], axis=1) @ self.coef + self.intercept


@dataclasses.dataclass
class ModelQuality:
    """
    Results of :func:`model_quality`.

    :param r2: ``r2[method]``: per-dimension held-out R² of the prediction (``"model"``: the sample mean)
    :param coverage: ``coverage[method][level]``: per-dimension share of true ``s′`` in the central interval
    :param rollout_error: ``rollout_error[method]``: normalised RMSE per open-loop step, shape ``(rollout_steps,)``
    :param next_observations: The held-out true ``s′``, shape ``(n, S)``
    :param predictions: ``predictions[method]``: the predicted ``s′``, shape ``(n, S)``
    :param settings: Sizes, sampler, init, number of levels, seed
    """

    r2: dict[str, np.ndarray]
    coverage: dict[str, dict[float, np.ndarray]]
    rollout_error: dict[str, np.ndarray]
    next_observations: np.ndarray
    predictions: dict[str, np.ndarray]
    settings: dict[str, Any]

    def scalars(self) -> dict[str, float]:
        """:return: Means over dimensions, e.g. ``next_state_r2``, ``next_state_r2_linear``, ``coverage_90``, ..."""
        result: dict[str, float] = {}
        for method in METHODS:
            suffix = "" if method == "model" else f"_{method}"
            result[f"next_state_r2{suffix}"] = float(np.mean(self.r2[method]))
            for level, values in self.coverage[method].items():
                result[f"coverage_{round(100 * level)}{suffix}"] = float(np.mean(values))
            if len(self.rollout_error.get(method, ())) > 0:
                result[f"rollout_nrmse_final{suffix}"] = float(self.rollout_error[method][-1])
        return result

    def to_markdown(self) -> str:
        """:return: A markdown table: one row per method, R² (mean and per dimension) and coverage per level"""
        levels = list(self.coverage["model"])
        header = "| predictor | R² (mean) | R² per dim | " + " | ".join(f"cover {level:.0%}" for level in levels) + " |"
        lines = [header, "|---" * (3 + len(levels)) + "|"]
        names = {"model": "Diff-SR samples (mean)", "identity": "s′ = s", "linear": "linear A[s; a] + b"}
        for method in METHODS:
            per_dim = ", ".join(f"{value:.3f}" for value in self.r2[method])
            cover = " | ".join(f"{np.mean(self.coverage[method][level]):.2f}" for level in levels)
            lines.append(f"| {names[method]} | {np.mean(self.r2[method]):.3f} | {per_dim} | {cover} |")
        if self.rollout_error.get("model") is not None and len(self.rollout_error["model"]) > 0:
            steps = self.rollout_error["model"].shape[0]
            shown = sorted({1, min(5, steps), min(10, steps), steps})
            lines += ["", "| open-loop step | " + " | ".join(str(k) for k in shown) + " |", "|---" * (1 + len(shown)) + "|"]
            for method in METHODS:
                cells = " | ".join(f"{self.rollout_error[method][k - 1]:.3f}" for k in shown)
                lines.append(f"| {names[method]} | {cells} |")
        return "\n".join(lines)


def check_model_and_env(model: Any, env: gym.Env | None = None) -> None:
    """
    :param model: The model to diagnose
    :param env: The held-out env (optional)
    :raises ValueError: If the model has no score head, its observations are not a vector Box, or the env's spaces
        differ from the model's
    """
    representation = getattr(model, "representation", None)
    if getattr(representation, "score_head", None) is None:
        name = type(model).__name__
        raise ValueError(
            f"The one-step model needs a DiffRepSAC, DiffRepCrossQ or DiffRepTD3 model (a score head), got {name}"
        )
    space = model.observation_space
    if not isinstance(space, spaces.Box) or len(space.shape) != 1:
        raise ValueError(f"The model-quality diagnostics need a vector Box observation space, the model has {space}")
    if env is not None and (env.observation_space != space or env.action_space != model.action_space):
        raise ValueError(
            f"Env mismatch: the env has observation space {env.observation_space} and action space {env.action_space}, "
            f"the model {space} and {model.action_space}"
        )


def _policy_action(model: Any, observation: np.ndarray, deterministic: bool) -> np.ndarray:
    """The policy's env action for one raw observation (normalised first when the model has ``VecNormalize``)."""
    obs = observation[None]
    if model._vec_normalize_env is not None:
        obs = model._vec_normalize_env.normalize_obs(obs)
    return model.predict(obs, deterministic=deterministic)[0][0]


def collect_segments(
    model: Any, env: gym.Env, n_segments: int, length: int, seed: int = 0, deterministic: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """
    Held-out segments of ``length`` consecutive policy steps, one per fresh episode (reset with seed ``seed + i``);
    an episode that ends early is discarded (at most ``10 · n_segments`` tries).

    :param model: The trained model
    :param env: A separate env instance (never the training env)
    :param n_segments: Number of segments
    :param length: Steps per segment (>= 1)
    :param seed: Seed of the first reset
    :param deterministic: Whether the policy's actions are deterministic
    :return: ``(observations (n, length + 1, S), actions (n, length, dim(A)))``, actions in env units
    """
    observations: list[np.ndarray] = []
    actions: list[np.ndarray] = []
    for attempt in range(10 * n_segments):
        if len(observations) == n_segments:
            break
        obs, _ = env.reset(seed=seed + attempt)
        path, taken = [np.asarray(obs, np.float64)], []
        for _ in range(length):
            action = _policy_action(model, path[-1].astype(np.float32), deterministic)
            obs, _, terminated, truncated, _ = env.step(action)
            path.append(np.asarray(obs, np.float64))
            taken.append(np.asarray(action, np.float64))
            if (terminated or truncated) and len(taken) < length:
                break
        if len(taken) == length:
            observations.append(np.stack(path))
            actions.append(np.stack(taken))
    if len(observations) < n_segments:
        raise ValueError(f"Only {len(observations)} of {n_segments} episodes lasted {length} steps: use shorter segments")
    return np.stack(observations), np.stack(actions)


def buffer_transitions(model: Any, max_transitions: int = 100_000) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    :param model: A model whose replay buffer holds transitions
    :param max_transitions: Use at most the latest this many
    :return: ``(s, a scaled to [−1, 1], s′)`` of the replay buffer (env units, as stored), each ``(n, ·)``
    """
    buffer = model.replay_buffer
    if buffer is None or buffer.size() == 0:
        raise ValueError("The baselines are fitted on the replay buffer, which is empty: train the model or load its buffer")
    size = buffer.buffer_size if buffer.full else buffer.pos
    order = np.arange(buffer.pos - size, buffer.pos) % buffer.buffer_size
    order = order[-max(1, max_transitions // buffer.n_envs) :]
    next_obs = (
        buffer.observations[(order + 1) % buffer.buffer_size]
        if buffer.optimize_memory_usage
        else buffer.next_observations[order]
    )

    def flat(values: np.ndarray) -> np.ndarray:
        return values.reshape(-1, values.shape[-1]).astype(np.float64)

    return flat(buffer.observations[order]), flat(buffer.actions[order]), flat(next_obs)


def _model_rollout(
    model: Any, start: np.ndarray, actions: np.ndarray, sample_kwargs: dict[str, Any], progress: Any
) -> np.ndarray:
    """Open-loop rollout of the sample mean: ``ŝ_{t+1} = mean of n samples of P(·|ŝ_t, a_t)``, shape ``(n, K, S)``."""
    kwargs = {key: value for key, value in sample_kwargs.items() if key != "seed"}
    states, path = start, []
    for t in range(actions.shape[1]):
        samples = model.sample_next_observations(
            states.astype(np.float32), actions[:, t], seed=sample_kwargs["seed"] + t + 1, **kwargs
        )
        states = np.asarray(samples, np.float64).mean(1)
        path.append(states)
        progress.update(1)
    return np.stack(path, axis=1)


def _baseline_rollout(baselines: LinearBaselines, name: str, start: np.ndarray, actions: np.ndarray) -> np.ndarray:
    states, path = start, []
    for t in range(actions.shape[1]):
        states = baselines.predict(name, states, actions[:, t])
        path.append(states)
    return np.stack(path, axis=1)


def _rollout_errors(
    model: Any,
    baselines: LinearBaselines,
    segments: tuple[np.ndarray, np.ndarray],
    sample_kwargs: dict[str, Any],
    progress: Any,
) -> dict[str, np.ndarray]:
    """Normalised RMSE per open-loop step of the model (sample mean fed back) and the baselines, on held-out segments."""
    paths, actions = segments
    scaled = model.policy.scale_action(actions.reshape(-1, actions.shape[-1])).reshape(actions.shape)
    truth, start = paths[:, 1:], paths[:, 0]
    rollouts = {"model": _model_rollout(model, start, actions, sample_kwargs, progress)}
    for name in ("identity", "linear"):
        rollouts[name] = _baseline_rollout(baselines, name, start, scaled)
    scale = np.where(baselines.next_std > 1e-12, baselines.next_std, 1.0)
    return {name: np.sqrt((((path - truth) / scale) ** 2).mean(axis=(0, 2))) for name, path in rollouts.items()}


def _check_sizes(n_transitions: int, n_samples: int, rollout_steps: int, n_rollouts: int) -> None:
    for name, value, low in (("n_transitions", n_transitions, 2), ("n_samples", n_samples, 1), ("n_rollouts", n_rollouts, 1)):
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
            raise ValueError(f"{name} must be an int >= {low}, got {value!r}")
    if isinstance(rollout_steps, bool) or not isinstance(rollout_steps, int | np.integer) or rollout_steps < 0:
        raise ValueError(f"rollout_steps must be an int >= 0, got {rollout_steps!r}")


def resolve_sampling(model: Any, sampler: str, steps: int | None, init: str | None) -> dict[str, Any]:
    """
    :return: The sampler settings :func:`model_quality` uses: ``init`` resolved as ``sample_next_observations`` does
        (``"moment-matched"`` when the replay buffer holds transitions), ``steps`` capped at the schedule's levels
    """
    if init is None:
        init = "moment-matched" if model.replay_buffer is not None and model.replay_buffer.size() > 0 else "standard"
    n_levels = model.diffusion_schedule.n_levels
    return dict(sampler=sampler, init=init, steps=n_levels if steps is None else min(int(steps), n_levels))


def model_quality(
    model: Any,
    env: str | gym.Env | None = None,
    n_transitions: int = 200,
    n_samples: int = 32,
    rollout_steps: int = 20,
    n_rollouts: int = 8,
    sampler: str = "langevin",
    steps: int | None = 100,
    init: str | None = None,
    seed: int = 0,
    deterministic: bool = True,
    progress_bar: bool = True,
) -> ModelQuality:
    """
    One-step and open-loop quality of the learned model on held-out transitions, against the identity and linear
    baselines fitted on the replay buffer (see the module docstring).

    :param model: A trained ``DiffRepSAC``, ``DiffRepCrossQ`` or ``DiffRepTD3`` with a replay buffer (vector Box observations)
    :param env: The held-out env: an env, an env id, or ``None`` (a new instance of the model's env id)
    :param n_transitions: Held-out one-step transitions (from ``n_transitions`` fresh episodes, each after
        ``U{0..50}`` policy steps, so that they cover more than the start distribution)
    :param n_samples: Samples per ``(s, a)`` (the sample mean, and the intervals)
    :param rollout_steps: ``K``, open-loop steps (0: none)
    :param n_rollouts: Held-out segments rolled out
    :param sampler: ``"langevin"`` or ``"ancestral"``
    :param steps: Noise levels the sampler visits (``None``: all; capped at the schedule's)
    :param init: Sampler start (``None``: as ``sample_next_observations`` picks it)
    :param seed: Seed of the held-out episodes and the sampler
    :param deterministic: Whether the held-out rollouts use the deterministic policy
    :param progress_bar: Show a tqdm bar over the sampler calls
    :return: The scores and predictions
    """
    from tqdm.auto import tqdm

    _check_sizes(n_transitions, n_samples, rollout_steps, n_rollouts)
    check_model_and_env(model)
    eval_env = _resolve_env(model, env)
    check_model_and_env(model, eval_env)
    training = buffer_transitions(model)
    baselines = LinearBaselines.fit(*training)
    sampling = resolve_sampling(model, sampler, steps, init)
    rng = np.random.default_rng(seed)
    observations, actions, next_observations = _held_out_transitions(model, eval_env, n_transitions, rng, seed, deterministic)
    scaled = model.policy.scale_action(actions)
    progress = tqdm(total=1 + rollout_steps, desc="Model quality: sampler calls", disable=not progress_bar)
    sample_kwargs = dict(n_samples=int(n_samples), seed=seed, **sampling)
    samples = np.asarray(model.sample_next_observations(observations.astype(np.float32), actions, **sample_kwargs), np.float64)
    progress.update(1)
    predictions = {"model": samples.mean(1)}
    coverage: dict[str, dict[float, np.ndarray]] = {
        "model": {q: sample_coverage(next_observations, samples, q) for q in COVERAGE_LEVELS}
    }
    for name in ("identity", "linear"):
        predictions[name] = baselines.predict(name, observations, scaled)
        coverage[name] = {
            q: gaussian_coverage(next_observations, predictions[name], baselines.residual_std[name], q)
            for q in COVERAGE_LEVELS
        }
    rollout_error: dict[str, np.ndarray] = {method: np.zeros(0) for method in METHODS}
    if rollout_steps > 0:
        segments = collect_segments(model, eval_env, n_rollouts, rollout_steps, seed + 10_000, deterministic)
        rollout_error = _rollout_errors(model, baselines, segments, sample_kwargs, progress)
    progress.close()
    if not isinstance(env, gym.Env):
        eval_env.close()
    settings = dict(
        n_transitions=n_transitions, n_samples=int(n_samples), rollout_steps=rollout_steps, n_rollouts=n_rollouts,
        seed=seed, deterministic=deterministic, n_train=int(training[0].shape[0]),
        rollout_feedback="sample mean", baseline_intervals="Gaussian, training residual std", **sampling,
    )  # fmt: skip
    r2 = {name: per_dimension_r2(next_observations, prediction) for name, prediction in predictions.items()}
    return ModelQuality(r2, coverage, rollout_error, next_observations, predictions, settings)


def _resolve_env(model: Any, env: str | gym.Env | None) -> gym.Env:
    if isinstance(env, gym.Env):
        return env
    if env is None:
        training_env = model.get_env()
        spec = training_env.get_attr("spec")[0] if training_env is not None else None
        if spec is None:
            raise ValueError("The model has no env with a registered id: pass env (an env or an env id)")
        env = spec.id
    return gym.make(str(env))


def _held_out_transitions(
    model: Any, env: gym.Env, n: int, rng: np.random.Generator, seed: int, deterministic: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` transitions, one per fresh episode (seed ``seed + i``), each after ``U{0..50}`` policy steps."""
    observations, actions, next_observations = [], [], []
    for i in range(n):
        obs, _ = env.reset(seed=seed + i)
        for _ in range(int(rng.integers(0, 51))):
            obs, _, terminated, truncated, _ = env.step(_policy_action(model, np.asarray(obs), deterministic))
            if terminated or truncated:
                obs, _ = env.reset()
        action = _policy_action(model, np.asarray(obs), deterministic)
        next_obs, *_ = env.step(action)
        observations.append(np.asarray(obs, np.float64))
        actions.append(np.asarray(action, np.float64))
        next_observations.append(np.asarray(next_obs, np.float64))
    return np.stack(observations), np.stack(actions), np.stack(next_observations)
