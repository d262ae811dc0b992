"""A linear-Gaussian toy env with a known transition law, ``s′ = A s + B a + N(0, Σ)``, for one-step model tests."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

#: ``A``, ``B`` and the noise std of the transition ``s′ = A s + B a + diag(NOISE_STD) ε``.
A = np.array([[0.9, 0.2], [-0.1, 0.8]], dtype=np.float32)
B = np.array([[0.5], [-0.3]], dtype=np.float32)
NOISE_STD = np.array([0.15, 0.1], dtype=np.float32)


class LinearGaussianEnv(gym.Env):
    """
    ``s ∈ R²``, ``a ∈ [-1, 1]``, ``s′ = A s + B a + diag(NOISE_STD) ε``; reward ``−‖s‖²``; ``s_0 ~ N(0, I)``;
    ``episode_length`` steps (truncation).

    :param episode_length: Steps per episode
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, episode_length: int = 50) -> None:
        self.episode_length = episode_length
        self.observation_space = spaces.Box(-np.inf, np.inf, (2,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self._state = np.zeros(2, np.float32)
        self._steps = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self._state = self.np_random.normal(size=2).astype(np.float32)
        self._steps = 0
        return self._state.copy(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        action = np.clip(np.asarray(action, np.float32), -1.0, 1.0)
        noise = NOISE_STD * self.np_random.normal(size=2).astype(np.float32)
        self._state = (A @ self._state + B @ action + noise).astype(np.float32)
        self._steps += 1
        reward = -float(self._state @ self._state)
        return self._state.copy(), reward, False, self._steps >= self.episode_length, {}
