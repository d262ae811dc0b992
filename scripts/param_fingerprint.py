"""
Fingerprint of fixed-seed DiffRepSAC and DiffRepCrossQ runs: SHA-256 of every parameter, buffer and optimizer state
after N env steps.

Refactors must not change what is learned: run this before and after a change and compare the printed digests
(bit-identical on the same machine and torch build).

    python scripts/param_fingerprint.py --steps 300 > before.txt
    ... change the code ...
    python scripts/param_fingerprint.py --steps 300 | diff before.txt -

``tests/data/param_fingerprints_0.2.0.txt`` holds the digests of 0.2.0 (before the core restructuring, #26) at 300
steps, sorted, with torch 2.13.0+cpu on an AMD EPYC with one torch thread: on such a machine,
``python scripts/param_fingerprint.py | sort | diff tests/data/param_fingerprints_0.2.0.txt -`` prints nothing.
"""

from __future__ import annotations

import argparse
import hashlib
from typing import Any

import numpy as np
import torch as th

from stable_baselines3 import HerReplayBuffer
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.envs import BitFlippingEnv, FakeImageEnv

from sb3_diffrep import DiffRepCrossQ, DiffRepSAC

SMALL = dict(net_arch=[64], psi_dim=32, psi_net_arch=[64], score_net_arch=[64], critic_net_arch=[64], rff_dim=32)
#: DiffRepCrossQ's heads take their widths from net_arch["qf"] (it has no critic_net_arch).
SMALL_CROSSQ = dict(net_arch=dict(pi=[64], qf=[64]), psi_dim=32, psi_net_arch=[64], score_net_arch=[64], rff_dim=32)
HER = dict(replay_buffer_class=HerReplayBuffer, replay_buffer_kwargs=dict(n_sampled_goal=2, goal_selection_strategy="future"))


def bit_flipping() -> BitFlippingEnv:
    return BitFlippingEnv(n_bits=4, continuous=True, max_steps=8)


def fake_images() -> FakeImageEnv:
    env = FakeImageEnv(screen_height=36, screen_width=36, n_channels=1, discrete=False)
    env.observation_space.seed(0)  # its observations are samples of the space, which the model's seed does not seed
    return env


#: name → (algorithm, policy, env id or env factory, keyword arguments)
CONFIGS: dict[str, tuple[type[BaseAlgorithm], str, Any, dict[str, Any]]] = {
    "defaults": (DiffRepSAC, "MlpPolicy", "Pendulum-v1", {}),
    "defaults-hopper": (DiffRepSAC, "MlpPolicy", "Hopper-v5", dict(policy_kwargs=SMALL)),
    "bilinear": (DiffRepSAC, "MlpPolicy", "Pendulum-v1", dict(policy_kwargs=dict(score_model="bilinear"))),
    "ema_next+ucb+eps": (
        DiffRepSAC,
        "MlpPolicy",
        "Pendulum-v1",
        dict(psi_target_mode="ema_next", ucb_coef=0.1, exploration_epsilon=0.1, ortho_coef=0.01, policy_kwargs=SMALL),
    ),
    "ema+epsilon+vp": (
        DiffRepSAC,
        "MlpPolicy",
        "Pendulum-v1",
        dict(psi_target_mode="ema", score_target="epsilon", noise_schedule="vp", n_noise_levels=50, policy_kwargs=SMALL),
    ),
    "fixed-ent+target2": (
        DiffRepSAC,
        "MlpPolicy",
        "Pendulum-v1",
        dict(ent_coef=0.2, target_update_interval=2, representation_updates=2, policy_kwargs=SMALL),
    ),
    "no-reward-head": (
        DiffRepSAC,
        "MlpPolicy",
        "Pendulum-v1",
        dict(reward_coef=0.0, representation_updates=0, policy_kwargs=SMALL),
    ),
    # Added before the core restructuring (#26): the other code paths of DiffRepSAC, and DiffRepCrossQ.
    "critic-psi+pretrain+interval2": (
        DiffRepSAC,
        "MlpPolicy",
        "Pendulum-v1",
        dict(critic_trains_psi=True, representation_pretrain_steps=20, representation_interval=2, policy_kwargs=SMALL),
    ),
    "neurips2024": (DiffRepSAC, "MlpPolicy", "Pendulum-v1", dict(variant="neurips2024", policy_kwargs=SMALL)),
    "spectral2025": (DiffRepSAC, "MlpPolicy", "Pendulum-v1", dict(variant="spectral2025", policy_kwargs=SMALL)),
    "sde+shared-extractor": (
        DiffRepSAC,
        "MlpPolicy",
        "Pendulum-v1",
        dict(use_sde=True, policy_kwargs=dict(SMALL, share_features_extractor=True)),
    ),
    "cnn": (DiffRepSAC, "CnnPolicy", fake_images, dict(batch_size=32, buffer_size=1000, policy_kwargs=SMALL)),
    "multi-input+her": (DiffRepSAC, "MultiInputPolicy", bit_flipping, dict(batch_size=32, policy_kwargs=SMALL, **HER)),
    "crossq-defaults": (DiffRepCrossQ, "MlpPolicy", "Pendulum-v1", {}),
    "crossq-small-hopper": (DiffRepCrossQ, "MlpPolicy", "Hopper-v5", dict(policy_kwargs=SMALL_CROSSQ)),
    "crossq-critic-psi+pretrain+eps": (
        DiffRepCrossQ,
        "MlpPolicy",
        "Pendulum-v1",
        dict(
            critic_trains_psi=True,
            representation_pretrain_steps=20,
            exploration_epsilon=0.1,
            policy_delay=2,
            policy_kwargs=SMALL_CROSSQ,
        ),
    ),
    "crossq-psi-bn+fixed-ent": (
        DiffRepCrossQ,
        "MlpPolicy",
        "Pendulum-v1",
        dict(ent_coef=0.1, representation_updates=2, policy_kwargs=dict(SMALL_CROSSQ, psi_batch_norm=True)),
    ),
}


def fingerprint(model: DiffRepSAC | DiffRepCrossQ) -> str:
    """:return: The first 16 hex digits of the SHA-256 of the policy's state dict and every optimizer's state"""
    digest = hashlib.sha256()
    for name, tensor in sorted(model.policy.state_dict().items()):
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    for optimizer in [model.actor.optimizer, model.critic.optimizer, model.representation.optimizer, model.ent_coef_optimizer]:
        if optimizer is None:
            continue
        for state in optimizer.state.values():
            for key, value in sorted(state.items()):
                digest.update(key.encode())
                digest.update(
                    value.detach().cpu().contiguous().numpy().tobytes() if th.is_tensor(value) else repr(value).encode()
                )
    return digest.hexdigest()[:16]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--configs", nargs="+", choices=list(CONFIGS), default=list(CONFIGS))
    args = parser.parse_args()
    th.set_num_threads(1)
    for name in args.configs:
        algorithm, policy, env, kwargs = CONFIGS[name]
        model = algorithm(policy, env if isinstance(env, str) else env(), learning_starts=100, seed=0, **kwargs)
        model.learn(args.steps)
        obs = model.observation_space.sample()
        obs = {key: np.zeros_like(value) for key, value in obs.items()} if isinstance(obs, dict) else np.zeros_like(obs)
        action, _ = model.predict(obs, deterministic=True)
        print(f"{name:32s} {fingerprint(model)} action={np.round(action, 6).tolist()}")


if __name__ == "__main__":
    main()
