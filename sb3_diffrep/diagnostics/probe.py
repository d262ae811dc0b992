"""
Q-expressiveness probe (the authors' rebuttal experiment for continuous control): how well is ``Q^{π_ε}`` linear in
the critic's frozen features φ, for policies ``π_ε`` that the critic was never trained on?

Under the linear-MDP factorisation (paper Sec. 3.1) ``Q^π = φᵀη^π`` for *every* π. The probe freezes φ after
training and, for ``π_ε`` = the trained policy with probability ε of a uniform random action,
ε ∈ {0, 0.2, …, 1}:

1. samples start pairs ``(s, a)`` from fresh rollouts of the trained policy (``s`` after a random number of steps
   in ``[0, warmup_steps]``; ``a`` uniform with probability ``start_action_epsilon``, the policy's otherwise) and
   saves the env state with :func:`sb3_diffrep.checkpoint.env_state.capture_env_state` (MuJoCo ``mj_getState``,
   classic-control attributes);
2. estimates ``Q^{π_ε}(s, a)`` by ``n_rollouts`` Monte-Carlo rollouts of horizon ``H`` from the restored state:
   ``Q̂ = mean over rollouts of Σ_{t<H} γ^t r_t`` (first action ``a``, then ``π_ε``);
3. fits ``Q̂ ≈ φᵀη + c`` by ridge regression on a random 75 % of the pairs and reports the held-out R² and
   relative residual ``‖Q − Q̂‖/‖Q‖`` (:func:`sb3_diffrep.diagnostics.regression.ridge_probe`).

**Truncation.** The rollouts estimate the ``H``-step value; the neglected tail is ``γ^H E[V^{π_ε}(s_H)]``, at most
``γ^H · max|r| / (1 − γ)`` (reported as ``settings["truncation_factor"] = γ^H``). ``horizon=None`` picks the smallest
``H`` with ``γ^H <= 0.01``. The ``H``-step value ``r + γ P V_{H−1}`` is itself linear in φ when P is, so the
truncation changes which function is probed, not whether it should be linear in φ. The envs are built without
their time limit inside the rollouts (``max_episode_steps = warmup_steps + H + 1``), so no rollout is truncated;
an episode that terminates contributes zero reward afterwards.

**Which φ.** The post-ELU features ``φ = ELU(W_0 · RFF_0(ψ(s, a)))`` of critic head 0 (the features Q_0 is linear
in, ``RFFHead.features``), on the ψ the critic reads; ``features="all_heads"`` concatenates the ``n_critics`` heads.
For a :class:`~sb3_diffrep.DiffRepCrossQ`, the output of the last hidden ReLU of head 0 (``PreNormRFFHead.features``)
on ψ after the critic's own normalisation of it (``critic.head_input``; ``psi_batch_norm``): Q is affine in it with
the batch renormalisation in evaluation mode, which is how the features are computed.

**Baselines**, of the same dimension: φ of an untrained policy of the same shape (the model's ``policy_class`` and
``policy_kwargs``, torch seed ``seed + 1``), and random Fourier features of the raw, standardised ``[s; a]``
(:class:`~sb3_diffrep.diagnostics.regression.RandomFeatureMap`). The **reward probe** fits ``r(s, a)`` (the first
reward of the rollouts) on the same features.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_diffrep.checkpoint.env_state import capture_env_state, restore_env_state
from sb3_diffrep.common.torch_layers import evaluation_mode
from sb3_diffrep.diagnostics.regression import RandomFeatureMap, RidgeFit, ridge_probe

__all__ = [
    "DEFAULT_EPSILONS",
    "ProbeResult",
    "critic_features",
    "monte_carlo_q",
    "q_expressiveness_probe",
    "restore_env",
    "snapshot_env",
]

DEFAULT_EPSILONS = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)
FEATURE_CHOICES = ("head0", "all_heads")
#: What the probe refuses a model without (the start of its error message).
_NEEDS_RFF_CRITIC = "The probe needs a DiffRepSAC, DiffRepCrossQ or DiffRepTD3 model (a critic with RFF heads)"
#: A policy for the rollouts: a batch of observations ``(n, ...)`` to a batch of env actions ``(n, dim(A))``.
PolicyFn = Callable[[np.ndarray], np.ndarray]


@dataclasses.dataclass
class ProbeResult:
    """
    Results of :func:`q_expressiveness_probe`.

    :param epsilons: The ε of the policies ``π_ε``
    :param q: ``q[features][ε]``: the ridge fit of ``Q^{π_ε}`` on ``features`` (``"trained"``, ``"untrained"``,
        ``"rff"``)
    :param reward: ``reward[features]``: the ridge fit of ``r(s, a)``
    :param q_values: The Monte-Carlo estimates, shape ``(n_states, len(epsilons))``
    :param q_standard_errors: Their standard errors over the rollouts (0 where ``n_rollouts = 1``)
    :param rewards: ``r(s, a)`` of the start pairs, shape ``(n_states,)``
    :param settings: The probe's settings (``n_states``, ``n_rollouts``, ``horizon``, ``gamma``,
        ``truncation_factor`` = γ^H, ``ridge_lambda``, ``seed``, ``feature_dim``, ...)
    """

    epsilons: list[float]
    q: dict[str, dict[float, RidgeFit]]
    reward: dict[str, RidgeFit]
    q_values: np.ndarray
    q_standard_errors: np.ndarray
    rewards: np.ndarray
    settings: dict[str, Any]

    def to_markdown(self) -> str:
        """:return: A markdown table: one row per feature set, held-out R² (relative residual) per ε and for r"""
        header = "| features | " + " | ".join(f"Q, ε={eps:g}" for eps in self.epsilons) + " | r |"
        rule = "|---" * (len(self.epsilons) + 2) + "|"
        rows = []
        for name, fits in self.q.items():
            cells = [f"{fit.r2:.3f} ({fit.relative_residual:.2g})" for fit in fits.values()]
            reward = self.reward[name]
            rows.append(f"| {name} | " + " | ".join(cells) + f" | {reward.r2:.3f} ({reward.relative_residual:.2g}) |")
        return "\n".join([header, rule, *rows])


def snapshot_env(env: gym.Env) -> dict[str, Any]:
    """
    :param env: A single (not vectorised) env
    :return: Its state, by :func:`~sb3_diffrep.checkpoint.env_state.capture_env_state`
    :raises ValueError: If part of the env's state cannot be captured (it does not pickle)
    """
    state = capture_env_state(DummyVecEnv([lambda: env]))
    if state["skipped"]:
        raise ValueError(f"The env's state cannot be captured (not picklable: {state['skipped']}); the probe needs it")
    return state


def restore_env(env: gym.Env, state: dict[str, Any]) -> None:
    """
    Restore a copy of ``state`` (from :func:`snapshot_env`) into ``env``, so that ``state`` can be restored again.

    :param env: An env built like the one the state was captured from
    :param state: The captured state
    """
    restore_env_state(DummyVecEnv([lambda: env]), copy.deepcopy(state))


def _epsilon_actions(actions: np.ndarray, epsilon: float, action_space: spaces.Box, rng: np.random.Generator) -> np.ndarray:
    """Replace each row of ``actions`` with probability ε by a uniform action of the (bounded) ``action_space``."""
    actions = np.array(actions, dtype=action_space.dtype).reshape(len(actions), *action_space.shape)
    explore = rng.random(len(actions)) < epsilon
    if explore.any():
        shape = (int(explore.sum()), *action_space.shape)
        actions[explore] = rng.uniform(action_space.low, action_space.high, size=shape).astype(action_space.dtype)
    return actions


def monte_carlo_q(
    envs: Sequence[gym.Env],
    state: dict[str, Any],
    first_action: np.ndarray,
    policy: PolicyFn,
    epsilon: float,
    horizon: int,
    gamma: float,
    rng: np.random.Generator,
) -> tuple[float, float, float]:
    """
    Monte-Carlo estimate of ``Q^{π_ε}(s, a)``: one rollout per env of ``envs``, each restored to ``state``, run in
    lockstep (one batched policy call per step): ``Σ_{t<H} γ^t r_t`` with ``a_0 = a`` and ``a_t ~ π_ε`` after.
    An episode that terminates (or is truncated) stops its rollout.

    :param envs: ``R`` envs built like the one ``state`` was captured from
    :param state: The start state (:func:`snapshot_env`)
    :param first_action: ``a``, in the env's action space
    :param policy: ``π`` (batch of observations to batch of actions)
    :param epsilon: Probability of a uniform action at each step after the first
    :param horizon: ``H >= 1``
    :param gamma: Discount ``γ``
    :param rng: Random generator of the ε draws and uniform actions
    :return: ``(mean, standard error, r(s, a) of the first rollout)``
    """
    action_space = envs[0].action_space
    assert isinstance(action_space, spaces.Box)
    for env in envs:
        restore_env(env, state)
    returns = np.zeros(len(envs))
    active = np.ones(len(envs), dtype=bool)
    observations: list[Any] = [None] * len(envs)
    actions = np.repeat(np.asarray(first_action, dtype=action_space.dtype)[None], len(envs), axis=0)
    first_reward = 0.0
    for t in range(horizon):
        if t > 0:
            indices = np.flatnonzero(active)
            batch = np.stack([observations[i] for i in indices])
            actions = np.zeros((len(envs), *action_space.shape), dtype=action_space.dtype)
            actions[indices] = _epsilon_actions(policy(batch), epsilon, action_space, rng)
        for i in np.flatnonzero(active):
            observations[i], reward, terminated, truncated, _ = envs[int(i)].step(actions[i])
            returns[i] += gamma**t * float(reward)
            active[i] = not (terminated or truncated)
            if t == 0 and i == 0:
                first_reward = float(reward)
        if not active.any():
            break
    error = float(returns.std(ddof=1) / math.sqrt(len(envs))) if len(envs) > 1 else 0.0
    return float(returns.mean()), error, first_reward


def _collect_start_pairs(
    env: gym.Env,
    policy: PolicyFn,
    n_states: int,
    warmup_steps: int,
    start_action_epsilon: float,
    rng: np.random.Generator,
    seed: int,
) -> tuple[np.ndarray, np.ndarray, list[dict[str, Any]]]:
    """
    :return: ``(observations, actions, states)`` of ``n_states`` start pairs, each from a fresh episode (reset with
        seed ``seed + i``) after ``U{0..warmup_steps}`` steps of ``policy``
    """
    action_space = env.action_space
    assert isinstance(action_space, spaces.Box)
    observations: list[np.ndarray] = []
    actions: list[np.ndarray] = []
    states: list[Any] = []
    while len(states) < n_states:
        obs, _ = env.reset(seed=seed + len(states))
        ended = False
        for _ in range(int(rng.integers(0, warmup_steps + 1))):
            obs, _, terminated, truncated, _ = env.step(policy(obs[None])[0])
            if terminated or truncated:
                ended = True
                break
        if ended:
            continue
        actions.append(_epsilon_actions(policy(obs[None]), start_action_epsilon, action_space, rng)[0])
        observations.append(np.asarray(obs))
        states.append(snapshot_env(env))
    return np.stack(observations), np.stack(actions), states


def critic_features(policy: Any, observations: np.ndarray, actions: np.ndarray, features: str = "head0") -> np.ndarray:
    """
    The critic's spectral features, on the ψ the critic reads (``critic.head_input(ψ(s, a))``): for DiffRepSAC
    ``φ = ELU(W_k · RFF_k(ψ(s, a)))`` (post-activation, ``RFFHead.features``), for DiffRepCrossQ the last hidden ReLU
    of a batch-renormalised head (``PreNormRFFHead.features``), computed in evaluation mode.

    :param policy: A ``DiffRepSACPolicy`` or ``DiffRepCrossQPolicy`` (every module left in the mode it was in)
    :param observations: Observations, shape ``(n, ...)``
    :param actions: Env actions, shape ``(n, dim(A))`` (scaled to ``[-1, 1]`` here, as stored in the replay buffer)
    :param features: ``"head0"`` (φ of Q head 0) or ``"all_heads"`` (the heads' φ concatenated)
    :return: Shape ``(n, features_dim)`` or ``(n, n_critics · features_dim)``
    """
    if features not in FEATURE_CHOICES:
        raise ValueError(f"Unknown features {features!r}: expected one of {list(FEATURE_CHOICES)}")
    critic = getattr(policy, "critic", None)
    heads = getattr(critic, "q_networks", None)
    if critic is None or heads is None or not hasattr(critic, "head_input") or not all(hasattr(h, "features") for h in heads):
        name = type(policy).__name__
        raise ValueError(f"{_NEEDS_RFF_CRITIC}; got {name}")
    obs_tensor, _ = policy.obs_to_tensor(observations)
    action_tensor = th.as_tensor(policy.scale_action(np.asarray(actions)), dtype=th.float32, device=policy.device)
    # Evaluation mode: batch-normalised heads (DiffRepCrossQ) use, and do not update, their running statistics.
    with evaluation_mode(policy), th.no_grad():
        psi = critic.head_input(critic.psi(obs_tensor, action_tensor))
        chosen = heads if features == "all_heads" else heads[:1]
        return th.cat([head.features(psi)[0] for head in chosen], dim=1).cpu().numpy().astype(np.float64)


def _untrained_policy(model: Any, seed: int) -> Any:
    """A policy of the model's class and ``policy_kwargs`` (same shape), initialised with torch seed ``seed``."""
    with th.random.fork_rng():
        th.manual_seed(seed)
        policy = model.policy_class(model.observation_space, model.action_space, model.lr_schedule, **model.policy_kwargs)
    return policy.to(model.device).eval()


def _check_model_and_env(model: Any, env: gym.Env) -> None:
    if not hasattr(model, "policy") or not hasattr(getattr(model.policy, "critic", None), "q_networks"):
        name = type(model).__name__
        raise ValueError(f"{_NEEDS_RFF_CRITIC}, got {name}")
    if not isinstance(model.observation_space, spaces.Box) or len(model.observation_space.shape) != 1:
        raise ValueError(f"The probe needs a vector Box observation space, the model has {model.observation_space}")
    if env.observation_space != model.observation_space or env.action_space != model.action_space:
        raise ValueError(
            f"Env mismatch: the env has observation space {env.observation_space} and action space {env.action_space}, "
            f"the model {model.observation_space} and {model.action_space}"
        )
    assert isinstance(env.action_space, spaces.Box)
    if not np.all(np.isfinite(env.action_space.low)) or not np.all(np.isfinite(env.action_space.high)):
        raise ValueError(f"π_ε draws uniform actions: the action space must be bounded, got {env.action_space}")


def _resolve_env_factory(model: Any, env: str | Callable[[], gym.Env] | None, max_steps: int) -> Callable[[], gym.Env]:
    if callable(env):
        return env
    if env is None:
        spec = model.get_env().get_attr("spec")[0] if model.get_env() is not None else None
        if spec is None:
            raise ValueError("The model has no env with a registered id: pass env (an env id or a callable)")
        env = spec.id
    env_id = str(env)
    return lambda: gym.make(env_id, max_episode_steps=max_steps)


def _estimate_q(
    make_env: Callable[[], gym.Env],
    policy: PolicyFn,
    states: list[dict[str, Any]],
    actions: np.ndarray,
    settings: dict[str, Any],
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    from tqdm.auto import tqdm

    epsilons = settings["epsilons"]
    envs = [make_env() for _ in range(settings["n_rollouts"])]
    values = np.zeros((len(states), len(epsilons)))
    errors = np.zeros_like(values)
    rewards = np.zeros(len(states))
    progress = tqdm(range(len(states)), desc="Q probe: Monte-Carlo rollouts", disable=not settings["progress_bar"])
    for i in progress:
        for j, epsilon in enumerate(epsilons):
            values[i, j], errors[i, j], rewards[i] = monte_carlo_q(
                envs, states[i], actions[i], policy, epsilon, settings["horizon"], settings["gamma"], rng
            )
    for env in envs:
        env.close()
    return values, errors, rewards


def _check_settings(n_states: int, n_rollouts: int, horizon: int | None, epsilons: Sequence[float], gamma: float) -> int:
    """:return: The horizon (``horizon``, or the smallest ``H`` with ``γ^H <= 0.01``)"""
    for name, value in (("n_states", n_states), ("n_rollouts", n_rollouts)):
        if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
            raise ValueError(f"{name} must be an int > 0, got {value!r}")
    if n_states < 4:
        raise ValueError(f"n_states must be >= 4 (a train and a held-out split), got {n_states}")
    if not all(0.0 <= eps <= 1.0 for eps in epsilons) or len(epsilons) == 0:
        raise ValueError(f"epsilons must be probabilities in [0, 1], got {list(epsilons)!r}")
    if not 0.0 < gamma < 1.0:
        raise ValueError(f"gamma must be in (0, 1), got {gamma!r}")
    if horizon is None:
        return max(1, math.ceil(math.log(0.01) / math.log(gamma)))
    if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon <= 0:
        raise ValueError(f"horizon must be an int > 0 or None, got {horizon!r}")
    return horizon


def q_expressiveness_probe(
    model: Any,
    env: str | Callable[[], gym.Env] | None = None,
    n_states: int = 200,
    n_rollouts: int = 4,
    horizon: int | None = None,
    epsilons: Sequence[float] = DEFAULT_EPSILONS,
    ridge_lambda: float = 1e-3,
    seed: int = 0,
    gamma: float | None = None,
    features: str = "head0",
    warmup_steps: int = 50,
    start_action_epsilon: float = 0.5,
    deterministic: bool = True,
    train_fraction: float = 0.75,
    progress_bar: bool = True,
) -> ProbeResult:
    """
    Run the Q-expressiveness probe (see the module docstring) on a trained ``DiffRepSAC``, ``DiffRepCrossQ`` or ``DiffRepTD3``.

    :param model: A trained ``DiffRepSAC``, ``DiffRepCrossQ`` or ``DiffRepTD3`` (vector Box observations, bounded Box actions)
    :param env: Env id, or a callable building a fresh env; ``None``: the id of the model's env. An id is built with
        ``max_episode_steps = warmup_steps + horizon + 1`` so that no rollout is cut by the time limit
    :param n_states: Number of start pairs ``(s, a)``
    :param n_rollouts: Monte-Carlo rollouts ``R`` per pair and ε
    :param horizon: Rollout horizon ``H`` (``None``: the smallest with ``γ^H <= 0.01``)
    :param epsilons: The ε of ``π_ε``
    :param ridge_lambda: ``λ`` of the ridge fit (per sample, on centred features)
    :param seed: Seed of the start states, the ε draws, the split, the RFF baseline (and ``seed + 1``: the untrained
        policy)
    :param gamma: Discount (``None``: the model's)
    :param features: ``"head0"`` or ``"all_heads"`` (see :func:`critic_features`)
    :param warmup_steps: Start states are taken after ``U{0..warmup_steps}`` policy steps of a fresh episode
    :param start_action_epsilon: Probability that the start action ``a`` is uniform instead of the policy's
    :param deterministic: Whether ``π`` is the policy's deterministic action (``False``: sampled)
    :param train_fraction: Fraction of the pairs the ridge regression is fitted on
    :param progress_bar: Show a tqdm bar over the start states
    :return: The held-out scores per feature set and ε, the reward probe and the estimates
    """
    gamma = float(model.gamma if gamma is None else gamma)
    horizon = _check_settings(n_states, n_rollouts, horizon, epsilons, gamma)
    make_env = _resolve_env_factory(model, env, warmup_steps + horizon + 1)
    probe_env = make_env()
    _check_model_and_env(model, probe_env)
    rng = np.random.default_rng(seed)

    def policy(observations: np.ndarray) -> np.ndarray:
        return model.predict(observations, deterministic=deterministic)[0]

    settings: dict[str, Any] = dict(
        n_states=n_states, n_rollouts=n_rollouts, horizon=horizon, gamma=gamma, truncation_factor=gamma**horizon,
        epsilons=[float(eps) for eps in epsilons], ridge_lambda=ridge_lambda, seed=seed, features=features,
        warmup_steps=warmup_steps, start_action_epsilon=start_action_epsilon, deterministic=deterministic,
        train_fraction=train_fraction, progress_bar=progress_bar,
    )  # fmt: skip
    observations, actions, states = _collect_start_pairs(
        probe_env, policy, n_states, warmup_steps, start_action_epsilon, rng, seed
    )
    probe_env.close()
    values, errors, rewards = _estimate_q(make_env, policy, states, actions, settings, rng)

    trained = critic_features(model.policy, observations, actions, features)
    raw = np.concatenate([observations, model.policy.scale_action(actions)], axis=1)
    feature_sets = {
        "trained": trained,
        "untrained": critic_features(_untrained_policy(model, seed + 1), observations, actions, features),
        "rff": RandomFeatureMap(raw.shape[1], trained.shape[1], kind="rff", seed=seed).fit(raw)(raw),
    }
    settings["feature_dim"] = trained.shape[1]
    epsilons = settings["epsilons"]
    q_fits = {
        name: {eps: ridge_probe(phi, values[:, j], ridge_lambda, train_fraction, seed) for j, eps in enumerate(epsilons)}
        for name, phi in feature_sets.items()
    }
    reward_fits = {name: ridge_probe(phi, rewards, ridge_lambda, train_fraction, seed) for name, phi in feature_sets.items()}
    return ProbeResult(list(epsilons), q_fits, reward_fits, values, errors, rewards, settings)
