"""Learning test: with library defaults, DiffRepSAC clearly beats a random policy on Pendulum-v1 in 8000 steps."""

import gymnasium as gym
import pytest
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

from sb3_diffrep import DiffRepSAC


@pytest.mark.slow
def test_pendulum_learns_with_library_defaults():
    # SB3 SAC reaches about -110 to -250 here; a random policy scores about -1200.
    model = DiffRepSAC("MlpPolicy", "Pendulum-v1", seed=0)
    model.learn(8000)
    mean_return, _ = evaluate_policy(model, Monitor(gym.make("Pendulum-v1")), n_eval_episodes=10, deterministic=True)
    assert mean_return > -400, mean_return
