"""Seeded runs on CPU are reproducible."""

import numpy as np
import torch as th

from sb3_diffrep import DiffRepSAC
from tests.helpers import tiny_kwargs


def _run(seed, **options):
    model = DiffRepSAC("MlpPolicy", "Pendulum-v1", seed=seed, device="cpu", **tiny_kwargs(**options))
    model.learn(250)
    observations = np.linspace(-1, 1, 24).reshape(8, 3)
    return model.predict(observations, deterministic=True)[0], model.replay_buffer.rewards[:250].copy(), model


def test_same_seed_same_run():
    for options in [dict(), dict(exploration_epsilon=0.3, psi_target_mode="ema_next", ucb_coef=0.1)]:
        actions_a, rewards_a, model_a = _run(3, **options)
        actions_b, rewards_b, model_b = _run(3, **options)
        np.testing.assert_array_equal(actions_a, actions_b)
        np.testing.assert_array_equal(rewards_a, rewards_b)
        for (name, p_a), p_b in zip(model_a.policy.state_dict().items(), model_b.policy.state_dict().values(), strict=True):
            assert th.equal(p_a, p_b), name


def test_other_seed_other_run():
    actions_a, rewards_a, _ = _run(3)
    actions_b, rewards_b, _ = _run(4)
    assert not np.array_equal(rewards_a, rewards_b)
    assert not np.array_equal(actions_a, actions_b)
