"""
Partial observability for MuJoCo tasks: hide the velocities, keep the positions.

The state-based POMDP protocol of µLV-Rep and Diff-SR masks the velocities of MuJoCo locomotion tasks, so that a
policy has to infer them from a history of observations (stack the last L observations with SB3's
``VecFrameStack``, the zoo's ``frame_stack``). :class:`MaskVelocityWrapper` keeps exactly the generalised
positions of a Gymnasium v5 MuJoCo observation (the ``qpos`` block, which those envs put first, as their
``observation_structure`` records) and drops everything else: ``qvel`` and, for Ant and Humanoid, the
velocity- and force-derived blocks (``cvel``, ``qfrc_actuator``, ``cfrc_ext``; Humanoid's ``cinert`` goes too).

In the zoo YAML (any task id)::

    env_wrapper: sb3_diffrep.common.wrappers.MaskVelocityWrapper
    frame_stack: 3

or use the registered ``<Task>-MaskedVel-v5`` ids (:mod:`sb3_diffrep.envs`).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces


def position_size(env: gym.Env) -> int:
    """
    :param env: A Gymnasium v5 MuJoCo env (possibly wrapped)
    :return: The number of leading observation entries that are generalised positions (``qpos`` block)
    :raises ValueError: If the env does not describe its observation layout
    """
    structure = getattr(env.unwrapped, "observation_structure", None)
    name = env.spec.id if env.spec is not None else type(env.unwrapped).__name__
    if not isinstance(structure, dict) or "qpos" not in structure or "qvel" not in structure:
        raise ValueError(
            f"MaskVelocityWrapper cannot tell positions from velocities in {name}'s observations: it needs a "
            f"Gymnasium v5 MuJoCo env whose observation starts with qpos and that records its layout in "
            f"`observation_structure` (HalfCheetah, Hopper, Walker2d, Ant, Humanoid, HumanoidStandup, Swimmer, "
            f"InvertedPendulum; not Reacher, Pusher or InvertedDoublePendulum, whose observations mix "
            f"transformed positions and velocities)"
        )
    return int(structure["qpos"])


class MaskVelocityWrapper(gym.ObservationWrapper):
    """
    Keep the generalised positions of a Gymnasium v5 MuJoCo observation (its first ``qpos`` entries), drop the rest.

    :param env: A Gymnasium v5 MuJoCo env with a flat ``Box`` observation (see :func:`position_size`)
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        if not isinstance(env.observation_space, spaces.Box) or len(env.observation_space.shape) != 1:
            raise ValueError(f"MaskVelocityWrapper needs a flat Box observation space, got {env.observation_space}")
        self.n_positions = position_size(env)
        space = env.observation_space
        self.observation_space = spaces.Box(
            low=space.low[: self.n_positions], high=space.high[: self.n_positions], dtype=space.dtype  # type: ignore[arg-type]
        )

    def observation(self, observation: np.ndarray) -> np.ndarray:
        return observation[: self.n_positions]
