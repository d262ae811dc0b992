"""The rebuttal's FrozenLake table (issue #12, part 4): the tabular MDP, exact evaluation, ψ, the 64-pair caveat."""

from collections import defaultdict

import gymnasium as gym
import numpy as np
import pytest

from sb3_diffrep.diagnostics.frozenlake import (
    epsilon_greedy_policy,
    evaluate_policy,
    format_frozenlake_table,
    frozenlake_mdp,
    frozenlake_table,
    state_action_inputs,
    train_psi,
    value_iteration,
)
from sb3_diffrep.diagnostics.regression import RandomFeatureMap, relative_residual, ridge_fit

EPSILONS = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)


@pytest.fixture(scope="module")
def mdp():
    return frozenlake_mdp()


def test_transition_matrix_matches_env(mdp):
    assert mdp.transitions.shape == (16, 4, 16)
    np.testing.assert_allclose(mdp.transitions.sum(axis=-1), 1.0, atol=1e-12)
    env = gym.make("FrozenLake-v1", is_slippery=True)
    for s in range(16):
        for a in range(4):
            expected = defaultdict(float)
            for prob, next_state, _, _ in env.unwrapped.P[s][a]:
                expected[next_state] += prob
            for next_state in range(16):
                assert mdp.transitions[s, a, next_state] == pytest.approx(expected[next_state])
    # And the env's steps follow it: from state 6, action 1 (down) goes to 5, 10 or 7, a third each.
    env.reset(seed=0)
    counts = np.zeros(16)
    for _ in range(600):
        env.unwrapped.s = 6
        counts[env.step(1)[0]] += 1
    np.testing.assert_allclose(counts / 600, mdp.transitions[6, 1], atol=0.08)


def test_rewards(mdp):
    assert mdp.rewards[14, 2] == pytest.approx(5.0 / 3.0)  # right from 14: the goal with probability 1/3
    assert mdp.rewards[4, 2] == pytest.approx(-1.0 / 3.0)  # right from 4: hole 5 with probability 1/3
    np.testing.assert_array_equal(mdp.rewards[mdp.terminal], 0.0)
    assert mdp.terminal.sum() == 5 and mdp.coordinates.min() == -1 and mdp.coordinates.max() == 1
    assert state_action_inputs(mdp).shape == (64, 6)


@pytest.mark.parametrize("epsilon", [0.0, 0.4, 1.0])
def test_policy_evaluation_satisfies_bellman(mdp, epsilon):
    _, greedy = value_iteration(mdp)
    policy = epsilon_greedy_policy(greedy, 4, epsilon)
    np.testing.assert_allclose(policy.sum(axis=1), 1.0)
    q = evaluate_policy(mdp, policy)
    values = (policy * q).sum(axis=1)
    np.testing.assert_allclose(q, mdp.rewards + mdp.gamma * mdp.transitions @ values, atol=1e-10)
    np.testing.assert_allclose(q[mdp.terminal], 0.0, atol=1e-12)


def test_value_iteration_is_optimal(mdp):
    q_star, greedy = value_iteration(mdp)
    np.testing.assert_allclose(q_star, mdp.rewards + mdp.gamma * mdp.transitions @ q_star.max(axis=1), atol=1e-9)
    greedy_q = evaluate_policy(mdp, epsilon_greedy_policy(greedy, 4, 0.0))
    np.testing.assert_allclose(greedy_q, q_star, atol=1e-8)
    assert q_star[0].max() > 0


def test_generic_features_fit_64_values(mdp):
    """The caveat: 64+ generic random features fit the 64 Q values to ~0; 8 do not."""
    _, greedy = value_iteration(mdp)
    inputs = state_action_inputs(mdp)
    for epsilon in EPSILONS:
        q = evaluate_policy(mdp, epsilon_greedy_policy(greedy, 4, epsilon)).ravel()
        for m, kind in [(64, "rff"), (256, "elu_rff")]:
            features = RandomFeatureMap(6, m, kind=kind, seed=3).fit(inputs)(inputs)
            coef, intercept = ridge_fit(features, q, 0.0)
            assert relative_residual(q, features @ coef + intercept) < 1e-8
        features = RandomFeatureMap(6, 8, kind="elu_rff", seed=3).fit(inputs)(inputs)
        coef, intercept = ridge_fit(features, q, 0.0)
        assert relative_residual(q, features @ coef + intercept) > 1e-2


def test_short_psi_training_lowers_score_loss(mdp):
    _, losses = train_psi(mdp, steps=150, batch_size=128, seed=0)
    assert losses["final_loss"] < losses["initial_loss"]
    _, untrained = train_psi(mdp, steps=0, seed=0)
    assert untrained["final_loss"] == pytest.approx(losses["initial_loss"])  # the same fixed evaluation batch


def test_frozenlake_table_smoke():
    table = frozenlake_table(feature_dims=(8, 64), seeds=(0,), train_steps=20, n_splits=2, progress_bar=False)
    assert set(table.in_sample) == {"diffsr", "random_psi", "raw"}
    for source in table.in_sample:
        assert table.in_sample[source][8].shape == (1, 6)
        assert np.isfinite(table.held_out[source][8]).all()
        assert table.in_sample[source][64].max() < 1e-8  # m >= 64 fits every Q exactly
    text = format_frozenlake_table(table)
    assert "rebuttal" in text and "1.2e-08" in text and "| raw [coords; one-hot] | 64 |" in text
    with pytest.raises(ValueError, match="feature_dims"):
        frozenlake_table(feature_dims=(0,), seeds=(0,))
