"""
Gymnasium ids for the paper's MBBL task variants that need more than a kwarg on an existing id.

* ``SlimHumanoid-v5``: MBBL's ``gym_slimhumanoid`` observation (qpos[2:] + qvel = 45 dims): ``Humanoid-v5`` without
  the cinert, cvel, qfrc_actuator and cfrc_ext blocks. It terminates when unhealthy (the "-ET" variant); pass
  ``terminate_when_unhealthy=False`` for MBBL's non-ET ``gym_nostopslimhumanoid``.

MBBL's ``gym_fant`` (27-dim Ant) is ``Ant-v5`` with ``include_cfrc_ext_in_observation=False``; the other MBBL
tasks map onto v5 defaults (see the README). Rewards are Gymnasium's, not MBBL's, so returns are not numerically
comparable with the paper's Table 1.

Importing this module registers the ids (idempotent); ``sb3_diffrep.zoo`` imports it.
"""

from __future__ import annotations

import gymnasium as gym

SLIM_HUMANOID_KWARGS = dict(
    include_cinert_in_observation=False,
    include_cvel_in_observation=False,
    include_qfrc_actuator_in_observation=False,
    include_cfrc_ext_in_observation=False,
)


def register_envs() -> None:
    """Register ``SlimHumanoid-v5`` with Gymnasium (no-op if already registered)."""
    if "SlimHumanoid-v5" not in gym.registry:
        gym.register(
            id="SlimHumanoid-v5",
            entry_point="gymnasium.envs.mujoco.humanoid_v5:HumanoidEnv",
            max_episode_steps=1000,
            kwargs=SLIM_HUMANOID_KWARGS,
        )


register_envs()
