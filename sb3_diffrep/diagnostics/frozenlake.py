"""
The authors' rebuttal table on FrozenLake: is ``Q^{π_ε}`` linear in Diff-SR features, for ε-uniform policies
around an optimal one?

Setting (what the rebuttal describes, with the choices it leaves open stated here):

* FrozenLake-v1, 4×4, slippery. The state is its grid coordinates ``(row, col)`` scaled to ``[−1, 1]`` (a continuous
  Box), the action a one-hot vector of size 4. Rewards ``+5`` for entering the goal and ``−1`` for entering a hole
  (``r(s, a) = Σ_{s′} P(s′|s, a) R(s′)``), terminal states absorbing with reward 0; ``γ = 0.95``.
* ``P(s′|s, a)`` is built from the env's ``unwrapped.P``; ``Q^{π_ε}`` is computed exactly by policy evaluation,
  ``(I − γ P_π) q = r``, for ``π_ε`` = ε-uniform around the greedy policy of value iteration.
* ψ(s, a) ∈ R^16 is an MLP on ``[coords; one-hot]`` (hidden ``[64, 64]``, ELU) trained by this library's denoising
  score matching of the next state's coordinates (:class:`~sb3_diffrep.common.NoiseSchedule`,
  :func:`~sb3_diffrep.common.make_score_head`, :func:`~sb3_diffrep.common.denoising_score_matching_loss`; the
  library defaults: energy head, Beta-CDF schedule of 1000 levels, σ = 0.449, ``"score"`` target) on transitions
  ``(s, a) ~ U(S × A)``, ``s′ ~ P(·|s, a)``.
* φ = ``ELU(W sin(Ω z + b))`` with **fixed** random ``Ω ~ N(0, I/d)`` (256 frequencies), ``b ~ U[0, 2π)`` and
  ``W ~ N(0, I/256)`` of shape ``(m, 256)``, ``z`` = ψ standardised over the 64 pairs
  (:class:`~sb3_diffrep.diagnostics.regression.RandomFeatureMap`, ``kind="elu_rff"``).
* Least squares ``Q ≈ φᵀη + c`` per ε; the residual is ``‖Q − Q̂‖ / ‖Q‖``.

**Caveat.** With ``16 × 4 = 64`` pairs, any 64 or more generic features fit the 64 values exactly: a tiny in-sample
residual at ``m >= 64`` says nothing about the representation. Hence the table also reports ``m < 64`` (8, 16, 32),
held-out residuals (fit on a random 75 % of the pairs, scored on the rest, averaged over splits) and the same feature
map on two inputs that carry no learned transition structure: ψ of the same architecture untrained
(``"random_psi"``), and the raw ``[coords; one-hot]`` (``"raw"``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.torch_layers import create_mlp
from torch import nn

from sb3_diffrep.common import NoiseSchedule, denoising_score_matching_loss, make_score_head
from sb3_diffrep.common.score_heads import ScoreHead
from sb3_diffrep.diagnostics.regression import RandomFeatureMap, relative_residual, ridge_fit, train_test_split

__all__ = [
    "REBUTTAL_RESIDUALS",
    "FrozenLakeMDP",
    "FrozenLakeTable",
    "epsilon_greedy_policy",
    "evaluate_policy",
    "format_frozenlake_table",
    "frozenlake_mdp",
    "frozenlake_table",
    "state_action_inputs",
    "train_psi",
    "value_iteration",
]

#: Relative residuals ‖Q − Q̂‖/‖Q‖ of the authors' rebuttal, per ε.
REBUTTAL_RESIDUALS = {0.0: 1.2e-8, 0.2: 3.6e-7, 0.4: 1.2e-7, 0.6: 4.9e-9, 0.8: 2.0e-8, 1.0: 9.2e-8}
FEATURE_SOURCES = ("diffsr", "random_psi", "raw")


@dataclasses.dataclass
class FrozenLakeMDP:
    """
    A tabular FrozenLake MDP.

    :param transitions: ``P(s′|s, a)``, shape ``(S, A, S)``
    :param rewards: Expected reward ``r(s, a)``, shape ``(S, A)``
    :param terminal: Whether each state is a hole or the goal, shape ``(S,)``
    :param coordinates: ``(row, col)`` of each state scaled to ``[−1, 1]``, shape ``(S, 2)``
    :param gamma: Discount
    """

    transitions: np.ndarray
    rewards: np.ndarray
    terminal: np.ndarray
    coordinates: np.ndarray
    gamma: float

    @property
    def n_states(self) -> int:
        return self.transitions.shape[0]

    @property
    def n_actions(self) -> int:
        return self.transitions.shape[1]


def frozenlake_mdp(
    map_name: str = "4x4", is_slippery: bool = True, gamma: float = 0.95, goal_reward: float = 5.0, hole_reward: float = -1.0
) -> FrozenLakeMDP:
    """
    Build the MDP from ``gym.make("FrozenLake-v1").unwrapped.P`` (duplicate next states are summed), with the
    rebuttal's rewards: ``goal_reward`` for entering the goal, ``hole_reward`` for entering a hole, 0 otherwise and
    from the (absorbing) terminal states.

    :param map_name: FrozenLake map (``"4x4"`` or ``"8x8"``)
    :param is_slippery: Slippery dynamics (each action moves in the intended or a perpendicular direction, 1/3 each)
    :param gamma: Discount, in ``(0, 1)``
    :param goal_reward: Reward for entering the goal
    :param hole_reward: Reward for entering a hole
    :return: The MDP
    """
    if not 0.0 < gamma < 1.0:
        raise ValueError(f"gamma must be in (0, 1), got {gamma!r}")
    env = gym.make("FrozenLake-v1", map_name=map_name, is_slippery=is_slippery)
    unwrapped: Any = env.unwrapped
    desc = np.asarray(unwrapped.desc).astype(str).ravel()
    n_states, n_actions, n_cols = len(desc), int(env.action_space.n), int(unwrapped.ncol)  # type: ignore[attr-defined]
    terminal = np.isin(desc, ["H", "G"])
    entry_reward = np.where(desc == "G", goal_reward, np.where(desc == "H", hole_reward, 0.0))
    transitions = np.zeros((n_states, n_actions, n_states))
    rewards = np.zeros((n_states, n_actions))
    for s in range(n_states):
        for a in range(n_actions):
            for prob, next_state, _, _ in unwrapped.P[s][a]:
                transitions[s, a, next_state] += prob
                rewards[s, a] += 0.0 if terminal[s] else prob * entry_reward[next_state]
    env.close()
    rows, cols = np.divmod(np.arange(n_states), n_cols)
    n_rows = n_states // n_cols
    coordinates = np.stack([2 * rows / (n_rows - 1) - 1, 2 * cols / (n_cols - 1) - 1], axis=1)
    return FrozenLakeMDP(transitions, rewards, terminal, coordinates, float(gamma))


def evaluate_policy(mdp: FrozenLakeMDP, policy: np.ndarray) -> np.ndarray:
    """
    Exact policy evaluation: ``Q = r + γ P V``, ``V(s′) = Σ_a′ π(a′|s′) Q(s′, a′)``, solved as the linear system
    ``(I − γ P_π) q = r`` over the ``S·A`` pairs.

    :param mdp: The MDP
    :param policy: ``π(a|s)``, shape ``(S, A)``, rows summing to 1
    :return: ``Q^π``, shape ``(S, A)``
    """
    n_states, n_actions = mdp.n_states, mdp.n_actions
    if policy.shape != (n_states, n_actions) or not np.allclose(policy.sum(axis=1), 1.0) or (policy < 0).any():
        raise ValueError(f"policy must be a ({n_states}, {n_actions}) array of probabilities, rows summing to 1")
    # P_π[(s, a), (s′, a′)] = P(s′|s, a) π(a′|s′)
    pair_transitions = (mdp.transitions[:, :, :, None] * policy[None, None]).reshape(n_states * n_actions, -1)
    system = np.eye(n_states * n_actions) - mdp.gamma * pair_transitions
    return np.linalg.solve(system, mdp.rewards.ravel()).reshape(n_states, n_actions)


def value_iteration(
    mdp: FrozenLakeMDP, tolerance: float = 1e-12, max_iterations: int = 100_000
) -> tuple[np.ndarray, np.ndarray]:
    """
    :param mdp: The MDP
    :param tolerance: Stop when the sup-norm change of Q is below this
    :param max_iterations: Upper bound on the sweeps
    :return: ``(Q*, greedy actions)`` of shapes ``(S, A)`` and ``(S,)``
    """
    q = np.zeros_like(mdp.rewards)
    for _ in range(max_iterations):
        updated = mdp.rewards + mdp.gamma * mdp.transitions @ q.max(axis=1)
        converged = np.abs(updated - q).max() < tolerance
        q = updated
        if converged:
            break
    return q, q.argmax(axis=1)


def epsilon_greedy_policy(greedy_actions: np.ndarray, n_actions: int, epsilon: float) -> np.ndarray:
    """
    :param greedy_actions: The greedy action of each state, shape ``(S,)``
    :param n_actions: ``A``
    :param epsilon: Probability of a uniform action
    :return: ``π_ε(a|s) = (1 − ε) 1[a = greedy(s)] + ε / A``, shape ``(S, A)``
    """
    if not 0.0 <= epsilon <= 1.0:
        raise ValueError(f"epsilon must be in [0, 1], got {epsilon!r}")
    policy = np.full((len(greedy_actions), n_actions), epsilon / n_actions)
    policy[np.arange(len(greedy_actions)), greedy_actions] += 1.0 - epsilon
    return policy


def state_action_inputs(mdp: FrozenLakeMDP) -> np.ndarray:
    """:return: ``[coords(s); one-hot(a)]`` of every pair in the order ``(s, a)`` row-major, shape ``(S·A, 2 + A)``"""
    coordinates = np.repeat(mdp.coordinates, mdp.n_actions, axis=0)
    one_hot = np.tile(np.eye(mdp.n_actions), (mdp.n_states, 1))
    return np.concatenate([coordinates, one_hot], axis=1)


def _make_psi(input_dim: int, psi_dim: int, net_arch: Sequence[int]) -> nn.Module:
    """A PsiNetwork-like MLP on ``[coords; one-hot]`` (ELU, as ψ's default activation)."""
    return nn.Sequential(*create_mlp(input_dim, psi_dim, list(net_arch), nn.ELU))


def _score_loss(psi: nn.Module, head: ScoreHead, schedule: NoiseSchedule, batch: tuple[th.Tensor, th.Tensor]) -> th.Tensor:
    inputs, next_coordinates = batch
    levels = schedule.sample_levels(inputs.shape[0])
    noisy, noise, alpha_bar = schedule.perturb(next_coordinates, levels)
    prediction = head(psi(inputs), noisy, levels, alpha_bar)
    return denoising_score_matching_loss(prediction, noise, alpha_bar, schedule.noise_scale, "score")


def _sample_transitions(
    mdp: FrozenLakeMDP, inputs: th.Tensor, batch_size: int, generator: th.Generator
) -> tuple[th.Tensor, th.Tensor]:
    """``(s, a) ~ U(S × A)``, ``s′ ~ P(·|s, a)``: ``([coords(s); one-hot(a)], coords(s′))``."""
    pairs = th.randint(0, inputs.shape[0], (batch_size,), generator=generator)
    rows = th.as_tensor(mdp.transitions.reshape(inputs.shape[0], -1), dtype=th.float32)[pairs]
    next_states = th.multinomial(rows, 1, generator=generator).squeeze(1)
    return inputs[pairs], th.as_tensor(mdp.coordinates, dtype=th.float32)[next_states]


def train_psi(
    mdp: FrozenLakeMDP,
    psi_dim: int = 16,
    net_arch: Sequence[int] = (64, 64),
    steps: int = 2000,
    batch_size: int = 256,
    learning_rate: float = 1e-3,
    seed: int = 0,
) -> tuple[nn.Module, dict[str, float]]:
    """
    Train ψ by denoising score matching of the next state's coordinates (see the module docstring).

    :param mdp: The MDP (transitions sampled from its ``P``)
    :param psi_dim: ``d``
    :param net_arch: Hidden widths of ψ (the score head ν has one hidden layer of 64)
    :param steps: Adam steps (0: return the untrained ψ)
    :param batch_size: Transitions per step
    :param learning_rate: Adam learning rate
    :param seed: Torch seed of the initialisation, the transitions and the noise
    :return: ``(ψ, {"initial_loss", "final_loss"})``: the score loss on one fixed held-out batch of 4096 transitions
        (fixed noise) before and after training
    """
    with th.random.fork_rng():
        th.manual_seed(seed)
        inputs = th.as_tensor(state_action_inputs(mdp), dtype=th.float32)
        psi = _make_psi(inputs.shape[1], psi_dim, net_arch)
        head = make_score_head("energy", state_dim=2, psi_dim=psi_dim, net_arch=[64], activation_fn=nn.ELU)
        schedule = NoiseSchedule("beta_cdf", 1000, noise_scale=0.449)
        generator = th.Generator().manual_seed(seed)
        evaluation_batch = _sample_transitions(mdp, inputs, 4096, th.Generator().manual_seed(seed + 10_000))

        def evaluation_loss() -> float:
            with th.random.fork_rng():
                th.manual_seed(seed + 20_000)
                return float(_score_loss(psi, head, schedule, evaluation_batch).detach())

        losses = {"initial_loss": evaluation_loss()}
        optimizer = th.optim.Adam([*psi.parameters(), *head.parameters()], lr=learning_rate)
        for _ in range(steps):
            loss = _score_loss(psi, head, schedule, _sample_transitions(mdp, inputs, batch_size, generator))
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        losses["final_loss"] = evaluation_loss()
    return psi.eval(), losses


def _residuals(
    features: np.ndarray, q: np.ndarray, n_splits: int, train_fraction: float, rng: np.random.Generator
) -> tuple[float, float]:
    """:return: ``(in-sample, mean held-out)`` relative residuals of the least-squares fit of ``q`` on ``[φ, 1]``"""
    coef, intercept = ridge_fit(features, q, 0.0)
    in_sample = relative_residual(q, features @ coef + intercept)
    held_out = []
    for _ in range(n_splits):
        train, test = train_test_split(len(q), train_fraction, rng)
        coef, intercept = ridge_fit(features[train], q[train], 0.0)
        held_out.append(relative_residual(q[test], features[test] @ coef + intercept))
    return in_sample, float(np.mean(held_out))


@dataclasses.dataclass
class FrozenLakeTable:
    """
    Results of :func:`frozenlake_table`.

    :param epsilons: The ε of ``π_ε``
    :param feature_dims: The feature dimensions ``m``
    :param seeds: The seeds (ψ's training and initialisation, the feature maps, the splits)
    :param in_sample: ``in_sample[source][m]``: ``‖Q − Q̂‖/‖Q‖`` on all 64 pairs, shape ``(n_seeds, n_epsilons)``;
        sources ``"diffsr"`` (trained ψ), ``"random_psi"`` (untrained ψ), ``"raw"`` (``[coords; one-hot]``)
    :param held_out: Same, fitted on 75 % of the pairs and scored on the rest (mean over the splits)
    :param score_losses: Per seed, ψ's score loss on a fixed batch before and after training
    :param settings: The other settings
    """

    epsilons: list[float]
    feature_dims: list[int]
    seeds: list[int]
    in_sample: dict[str, dict[int, np.ndarray]]
    held_out: dict[str, dict[int, np.ndarray]]
    score_losses: dict[int, dict[str, float]]
    settings: dict[str, Any]


def _source_inputs(mdp: FrozenLakeMDP, settings: dict[str, Any], seed: int) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """:return: The inputs of the feature map for each source, and the score losses of the trained ψ"""
    raw = state_action_inputs(mdp)
    raw_tensor = th.as_tensor(raw, dtype=th.float32)
    psi_kwargs = dict(psi_dim=settings["psi_dim"], net_arch=settings["psi_net_arch"], seed=seed)
    trained, losses = train_psi(mdp, steps=settings["train_steps"], batch_size=settings["batch_size"], **psi_kwargs)
    untrained, _ = train_psi(mdp, steps=0, **{**psi_kwargs, "seed": seed + 1})
    with th.no_grad():
        inputs = {"diffsr": trained(raw_tensor).numpy(), "random_psi": untrained(raw_tensor).numpy(), "raw": raw}
    return {name: values.astype(np.float64) for name, values in inputs.items()}, losses


def frozenlake_table(
    feature_dims: Sequence[int] = (8, 16, 32, 256),
    seeds: Sequence[int] = (0, 1, 2),
    epsilons: Sequence[float] = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0),
    gamma: float = 0.95,
    psi_dim: int = 16,
    psi_net_arch: Sequence[int] = (64, 64),
    n_frequencies: int = 256,
    train_steps: int = 2000,
    batch_size: int = 256,
    n_splits: int = 10,
    train_fraction: float = 0.75,
    progress_bar: bool = True,
) -> FrozenLakeTable:
    """
    The rebuttal's FrozenLake table, with its caveat checks (see the module docstring).

    :param feature_dims: Feature dimensions ``m`` (rows of ``W``)
    :param seeds: One ψ training run and one draw of the feature maps per seed
    :param epsilons: The ε of ``π_ε``
    :param gamma: Discount
    :param psi_dim: Dimension ``d`` of ψ
    :param psi_net_arch: Hidden widths of ψ
    :param n_frequencies: Number of frequencies of ``Ω``
    :param train_steps: Score-matching steps of ψ per seed
    :param batch_size: Transitions per step
    :param n_splits: Random 75/25 splits of the 64 pairs per fit
    :param train_fraction: Fraction of the pairs fitted on in the held-out scores
    :param progress_bar: Show a tqdm bar over the seeds
    :return: The residuals per source, ``m``, seed and ε
    """
    from tqdm.auto import tqdm

    if len(seeds) == 0 or not all(isinstance(m, int) and m > 0 for m in feature_dims):
        raise ValueError(f"Need at least one seed and positive int feature_dims, got {list(seeds)}, {list(feature_dims)}")
    mdp = frozenlake_mdp(gamma=gamma)
    greedy = value_iteration(mdp)[1]
    q_values = [evaluate_policy(mdp, epsilon_greedy_policy(greedy, mdp.n_actions, eps)).ravel() for eps in epsilons]
    settings: dict[str, Any] = dict(
        gamma=gamma, psi_dim=psi_dim, psi_net_arch=list(psi_net_arch), n_frequencies=n_frequencies,
        train_steps=train_steps, batch_size=batch_size, n_splits=n_splits, train_fraction=train_fraction,
    )  # fmt: skip
    shape = (len(seeds), len(epsilons))
    in_sample = {source: {m: np.zeros(shape) for m in feature_dims} for source in FEATURE_SOURCES}
    held_out = {source: {m: np.zeros(shape) for m in feature_dims} for source in FEATURE_SOURCES}
    score_losses = {}
    for i, seed in enumerate(tqdm(list(seeds), desc="FrozenLake table: seeds", disable=not progress_bar)):
        inputs, score_losses[seed] = _source_inputs(mdp, settings, seed)
        rng = np.random.default_rng(seed)
        for source, values in inputs.items():
            for m in feature_dims:
                feature_map = RandomFeatureMap(values.shape[1], m, "elu_rff", n_frequencies, seed=seed).fit(values)
                features = feature_map(values)
                for j, q in enumerate(q_values):
                    in_sample[source][m][i, j], held_out[source][m][i, j] = _residuals(
                        features, q, n_splits, train_fraction, rng
                    )
    return FrozenLakeTable(
        [float(e) for e in epsilons], list(feature_dims), list(seeds), in_sample, held_out, score_losses, settings
    )


def format_frozenlake_table(table: FrozenLakeTable) -> str:
    """
    :param table: Results of :func:`frozenlake_table`
    :return: Markdown: the rebuttal's row, then one row per source and ``m`` with the mean over seeds of the
        in-sample and the held-out relative residual ``‖Q − Q̂‖/‖Q‖`` per ε, then ψ's score losses
    """
    names = {"diffsr": "Diff-SR ψ (trained)", "random_psi": "random ψ (untrained)", "raw": "raw [coords; one-hot]"}
    header = "| features | m | " + " | ".join(f"ε={eps:g}: in-sample / held-out" for eps in table.epsilons) + " |"
    lines = [header, "|---|---|" + "---|" * len(table.epsilons)]
    rebuttal = [f"{REBUTTAL_RESIDUALS[eps]:.1e}" if eps in REBUTTAL_RESIDUALS else "–" for eps in table.epsilons]
    lines.append("| rebuttal (Diff-SR) | ? | " + " | ".join(f"{cell} / –" for cell in rebuttal) + " |")
    for source, by_dim in table.in_sample.items():
        for m, values in by_dim.items():
            cells = [
                f"{values[:, j].mean():.1e} / {table.held_out[source][m][:, j].mean():.1e}" for j in range(len(table.epsilons))
            ]
            lines.append(f"| {names[source]} | {m} | " + " | ".join(cells) + " |")
    losses = ", ".join(
        f"seed {seed}: {v['initial_loss']:.3f} → {v['final_loss']:.3f}" for seed, v in table.score_losses.items()
    )
    lines += ["", f"Score-matching loss of ψ on a fixed batch (before → after training): {losses}."]
    return "\n".join(lines)
