"""A tiny goal-conditioned env (gymnasium-robotics layout) for HER tests: move a point to a goal in the plane."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class PointGoalEnv(gym.Env):
    """
    ``observation`` = (x, y, vx, vy), ``achieved_goal`` = (x, y), ``desired_goal`` = a random target; actions are
    accelerations in [-1, 1]²; sparse reward 0 within ``distance_threshold`` of the goal, -1 otherwise; 30 steps.

    :param distance_threshold: Success radius
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, distance_threshold: float = 0.15) -> None:
        self.distance_threshold = distance_threshold
        box = spaces.Box(-np.inf, np.inf, (2,), np.float32)
        self.observation_space = spaces.Dict(
            observation=spaces.Box(-np.inf, np.inf, (4,), np.float32), achieved_goal=box, desired_goal=box
        )
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self._state = np.zeros(4, np.float32)
        self._goal = np.zeros(2, np.float32)
        self._steps = 0

    def _obs(self) -> dict[str, np.ndarray]:
        return {"observation": self._state.copy(), "achieved_goal": self._state[:2].copy(), "desired_goal": self._goal.copy()}

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        distance = np.linalg.norm(np.asarray(achieved_goal) - np.asarray(desired_goal), axis=-1)
        return -(distance > self.distance_threshold).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict[str, np.ndarray], dict]:
        super().reset(seed=seed)
        self._state = np.zeros(4, np.float32)
        self._goal = self.np_random.uniform(-0.5, 0.5, 2).astype(np.float32)
        self._steps = 0
        return self._obs(), {}

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict]:
        action = np.clip(action, -1.0, 1.0)
        velocity = 0.8 * self._state[2:] + 0.05 * action
        self._state = np.concatenate([self._state[:2] + velocity, velocity]).astype(np.float32)
        self._steps += 1
        obs = self._obs()
        reward = float(self.compute_reward(obs["achieved_goal"], obs["desired_goal"], None))
        info = {"is_success": reward == 0.0}
        return obs, reward, False, self._steps >= 30, info
