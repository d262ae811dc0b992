"""Q-expressiveness probe (issue #12, part 3): ridge probe, Monte-Carlo Q from restored env states, end to end."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC

from sb3_diffrep import DiffRepSAC
from sb3_diffrep.diagnostics.probe import critic_features
from sb3_diffrep.diagnostics import (
    RandomFeatureMap,
    monte_carlo_q,
    q_expressiveness_probe,
    restore_env,
    ridge_fit,
    ridge_probe,
    snapshot_env,
)
from tests.helpers import tiny_kwargs


class DriftEnv(gym.Env):
    """1-D state, ``s ← s + a``, reward ``−s²`` of the new state; never terminates."""

    observation_space = spaces.Box(-np.inf, np.inf, (1,), np.float64)
    action_space = spaces.Box(-1.0, 1.0, (1,), np.float64)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.s = float(self.np_random.uniform(-1.0, 1.0))
        return np.array([self.s]), {}

    def step(self, action):
        self.s += float(action[0])
        return np.array([self.s]), -(self.s**2), False, False, {}


def halving_policy(observations: np.ndarray) -> np.ndarray:
    return np.clip(-0.5 * observations, -1.0, 1.0)


def test_ridge_probe_linear_targets():
    rng = np.random.default_rng(0)
    features = rng.normal(size=(300, 12))
    targets = features @ rng.normal(size=12) + 3.0
    fit = ridge_probe(features, targets, ridge_lambda=1e-9, seed=1)
    assert fit.r2 > 1 - 1e-9 and fit.train_r2 > 1 - 1e-9
    assert fit.relative_residual < 1e-6
    assert (fit.n_train, fit.n_test) == (225, 75)
    _, intercept = ridge_fit(features, targets, 0.0)
    assert intercept == pytest.approx(3.0)


def test_ridge_probe_noise_features():
    rng = np.random.default_rng(0)
    fit = ridge_probe(rng.normal(size=(400, 20)), rng.normal(size=400), ridge_lambda=1e-3, seed=2)
    assert fit.r2 < 0.1
    assert fit.relative_residual > 0.9


def test_ridge_errors():
    with pytest.raises(ValueError, match="shape"):
        ridge_fit(np.zeros((5, 2)), np.zeros(4), 0.1)
    with pytest.raises(ValueError, match="ridge_lambda"):
        ridge_fit(np.zeros((5, 2)), np.zeros(5), -1.0)
    with pytest.raises(ValueError, match="kind"):
        RandomFeatureMap(3, 8, kind="poly")


def test_random_feature_map_shapes():
    inputs = np.random.default_rng(0).normal(size=(50, 3))
    for kind in RandomFeatureMap.KINDS:
        features = RandomFeatureMap(3, 8, kind=kind, seed=0).fit(inputs)(inputs)
        assert features.shape == (50, 8) and np.isfinite(features).all()


def _start(seed: int = 3) -> tuple[DriftEnv, dict]:
    env = DriftEnv()
    env.reset(seed=seed)
    return env, snapshot_env(env)


def test_monte_carlo_q_deterministic_policy():
    env, state = _start()
    s, a, gamma, horizon = env.s, 0.4, 0.9, 6
    # Direct sum: s_1 = s + a, then s_{t+1} = s_t / 2.
    next_state, expected = s + a, 0.0
    for t in range(horizon):
        expected += gamma**t * -(next_state**2)
        next_state *= 0.5
    envs = [DriftEnv() for _ in range(3)]
    rng = np.random.default_rng(0)
    mean, error, reward = monte_carlo_q(envs, state, np.array([a]), halving_policy, 0.0, horizon, gamma, rng)
    assert mean == pytest.approx(expected, rel=1e-12)
    assert error == pytest.approx(0.0, abs=1e-12)
    assert reward == pytest.approx(-((s + a) ** 2))
    # The start state is restored for every rollout, and it can be restored again.
    restore_env(env, state)
    assert env.s == s


def test_monte_carlo_q_uniform_policy():
    env, state = _start()
    s, a, gamma, horizon = env.s, -0.3, 0.8, 5
    # ε = 1: s_{t+1} = s_1 + Σ of t uniform actions on [−1, 1], so E[s_{t+1}²] = s_1² + t/3.
    expected = -sum(gamma**t * ((s + a) ** 2 + t / 3) for t in range(horizon))
    envs = [DriftEnv() for _ in range(2000)]
    mean, error, _ = monte_carlo_q(envs, state, np.array([a]), halving_policy, 1.0, horizon, gamma, np.random.default_rng(1))
    assert error > 0
    assert abs(mean - expected) < 4 * error


@pytest.fixture(scope="module")
def pendulum_model():
    model = DiffRepSAC("MlpPolicy", "Pendulum-v1", seed=0, **tiny_kwargs())
    return model.learn(200)


def test_probe_pendulum_end_to_end(pendulum_model):
    result = q_expressiveness_probe(pendulum_model, n_states=12, n_rollouts=2, horizon=8, seed=0, progress_bar=False)
    assert result.epsilons == [0.0, 0.2, 0.4, 0.6, 0.8, 1.0]
    assert set(result.q) == set(result.reward) == {"trained", "untrained", "rff"}
    for fits in result.q.values():
        assert list(fits) == result.epsilons
        for fit in fits.values():
            assert np.isfinite([fit.r2, fit.relative_residual, fit.train_r2]).all()
    assert all(np.isfinite(fit.r2) for fit in result.reward.values())
    assert result.q_values.shape == (12, 6) and np.isfinite(result.q_values).all()
    # A deterministic env and policy: at ε = 0 the restored rollouts agree, up to float32 rounding that depends on a
    # row's place in the batch on some CPUs (an AMD EPYC gives up to 7e-8 on returns of order 10).
    scale = float(np.abs(result.q_values).max())
    np.testing.assert_allclose(result.q_standard_errors[:, 0], 0.0, atol=1e-7 * max(scale, 1.0))
    assert result.settings["feature_dim"] == 32
    assert result.settings["truncation_factor"] == pytest.approx(0.99**8)
    assert "| trained |" in result.to_markdown()


def test_probe_errors(pendulum_model):
    with pytest.raises(ValueError, match="Env mismatch"):
        q_expressiveness_probe(pendulum_model, env="MountainCarContinuous-v0", n_states=4, horizon=2, progress_bar=False)
    with pytest.raises(ValueError, match="n_states"):
        q_expressiveness_probe(pendulum_model, n_states=2, horizon=2, progress_bar=False)
    with pytest.raises(ValueError, match="epsilons"):
        q_expressiveness_probe(pendulum_model, epsilons=[1.5], horizon=2, progress_bar=False)
    sac = SAC("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[8]), buffer_size=10)
    with pytest.raises(ValueError, match="critic with RFF heads"):
        q_expressiveness_probe(sac, n_states=4, horizon=2, progress_bar=False)


@pytest.mark.parametrize("psi_batch_norm", [False, True])
def test_crossq_features_are_what_q_reads(psi_batch_norm):
    """DiffRepCrossQ: Q of head 0 is its output layer applied to the probe's φ (ψ's normalisation included)."""
    from sb3_diffrep import DiffRepCrossQ
    from tests.test_diffrep_crossq import tiny

    th.set_num_threads(1)
    model = DiffRepCrossQ("MlpPolicy", "Pendulum-v1", **tiny(policy_kwargs=dict(psi_batch_norm=psi_batch_norm))).learn(200)
    observations = np.random.default_rng(0).normal(size=(6, 3)).astype(np.float32)
    actions = np.random.default_rng(1).uniform(-2, 2, size=(6, 1)).astype(np.float32)
    critic = model.policy.critic
    model.policy.set_training_mode(True)
    critic.set_bn_training_mode(False)  # as CrossQ leaves its critic between updates: modules in different modes
    modes = {name: module.training for name, module in model.policy.named_modules()}
    phi = critic_features(model.policy, observations, actions)
    assert {name: module.training for name, module in model.policy.named_modules()} == modes
    critic.set_training_mode(False)
    with th.no_grad():
        obs_tensor, _ = model.policy.obs_to_tensor(observations)
        q_values = critic(obs_tensor, th.as_tensor(model.policy.scale_action(actions)))[0]
        from_phi = critic.q_networks[0].output(th.as_tensor(phi, dtype=th.float32))
    np.testing.assert_allclose(from_phi.numpy(), q_values.numpy(), rtol=1e-5, atol=1e-5)
