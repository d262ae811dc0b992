"""
Gymnasium ids for the paper's MBBL task variants that need more than a kwarg on an existing id.

* ``SlimHumanoid-v5``: MBBL's ``gym_slimhumanoid`` observation (qpos[2:] + qvel = 45 dims): ``Humanoid-v5`` without
  the cinert, cvel, qfrc_actuator and cfrc_ext blocks. It terminates when unhealthy (the "-ET" variant); pass
  ``terminate_when_unhealthy=False`` for MBBL's non-ET ``gym_nostopslimhumanoid``.

MBBL's ``gym_fant`` (27-dim Ant) is ``Ant-v5`` with ``include_cfrc_ext_in_observation=False``; the other MBBL
tasks map onto v5 defaults (see docs/guide/rl_zoo.md). Rewards are Gymnasium's, not MBBL's, so returns are not numerically
comparable with the paper's Table 1.

* ``<Task>-MaskedVel-v5`` (HalfCheetah, Hopper, Walker2d, Ant, Humanoid, Swimmer, InvertedPendulum): the state-based
  POMDP versions, ``<Task>-v5`` with :class:`~sb3_diffrep.common.wrappers.MaskVelocityWrapper` (positions only).
  Stack a history of observations with the zoo's ``frame_stack`` (``VecFrameStack``); DiffRepSAC then diffuses the
  newest frame of the next observation.

Importing this module registers the ids (idempotent); ``sb3_diffrep.zoo`` imports it and also registers the
gymnasium-robotics envs (:func:`register_robotics_envs`), which rl_zoo3 2.9 does not import.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from sb3_diffrep.common.wrappers import MaskVelocityWrapper

SLIM_HUMANOID_KWARGS = dict(
    include_cinert_in_observation=False,
    include_cvel_in_observation=False,
    include_qfrc_actuator_in_observation=False,
    include_cfrc_ext_in_observation=False,
)


#: Registered POMDP id → its fully observed task.
MASKED_VELOCITY_TASKS = {
    f"{task}-MaskedVel-v5": f"{task}-v5"
    for task in ["HalfCheetah", "Hopper", "Walker2d", "Ant", "Humanoid", "Swimmer", "InvertedPendulum"]
}


def make_masked_velocity_env(base_id: str, **kwargs: Any) -> gym.Env:
    """
    :param base_id: A Gymnasium v5 MuJoCo id
    :param kwargs: Keyword arguments of ``gym.make(base_id)``
    :return: ``MaskVelocityWrapper(gym.make(base_id, **kwargs))``
    """
    return MaskVelocityWrapper(gym.make(base_id, **kwargs))


def base_env_id(env_id: str) -> str:
    """:return: The fully observed task of a ``-MaskedVel-v5`` id, else ``env_id`` itself"""
    return MASKED_VELOCITY_TASKS.get(env_id, env_id)


def register_envs() -> None:
    """Register ``SlimHumanoid-v5`` and the ``-MaskedVel-v5`` ids with Gymnasium (no-op if already registered)."""
    for env_id, base_id in MASKED_VELOCITY_TASKS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point="sb3_diffrep.envs:make_masked_velocity_env", kwargs={"base_id": base_id})
    if "SlimHumanoid-v5" not in gym.registry:
        gym.register(
            id="SlimHumanoid-v5",
            entry_point="gymnasium.envs.mujoco.humanoid_v5:HumanoidEnv",
            max_episode_steps=1000,
            kwargs=SLIM_HUMANOID_KWARGS,
        )


def register_robotics_envs() -> None:
    """Register the gymnasium-robotics envs (``FetchReach-v4``, ``FetchPush-v4``, ...) with Gymnasium, if installed."""
    try:
        import gymnasium_robotics
    except ImportError:  # pragma: no cover - gymnasium-robotics is a dependency, but keep the core usable without it
        return
    gym.register_envs(gymnasium_robotics)


register_envs()
