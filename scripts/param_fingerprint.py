"""
Fingerprint of a fixed-seed DiffRepSAC run: SHA-256 of every parameter, buffer and optimizer state after N env steps.

Refactors must not change what is learned: run this before and after a change and compare the printed digests
(bit-identical on the same machine and torch build).

    python scripts/param_fingerprint.py --steps 300 > before.txt
    ... change the code ...
    python scripts/param_fingerprint.py --steps 300 | diff before.txt -
"""

from __future__ import annotations

import argparse
import hashlib
from typing import Any

import numpy as np
import torch as th

from sb3_diffrep import DiffRepSAC

SMALL = dict(net_arch=[64], psi_dim=32, psi_net_arch=[64], score_net_arch=[64], critic_net_arch=[64], rff_dim=32)

#: name → (env id, DiffRepSAC keyword arguments)
CONFIGS: dict[str, tuple[str, dict[str, Any]]] = {
    "defaults": ("Pendulum-v1", {}),
    "defaults-hopper": ("Hopper-v5", dict(policy_kwargs=SMALL)),
    "bilinear": ("Pendulum-v1", dict(policy_kwargs=dict(score_model="bilinear"))),
    "ema_next+ucb+eps": (
        "Pendulum-v1",
        dict(psi_target_mode="ema_next", ucb_coef=0.1, exploration_epsilon=0.1, ortho_coef=0.01, policy_kwargs=SMALL),
    ),
    "ema+epsilon+vp": (
        "Pendulum-v1",
        dict(psi_target_mode="ema", score_target="epsilon", noise_schedule="vp", n_noise_levels=50, policy_kwargs=SMALL),
    ),
    "fixed-ent+target2": ("Pendulum-v1", dict(ent_coef=0.2, target_update_interval=2, feature_updates=2, policy_kwargs=SMALL)),
    "no-reward-head": ("Pendulum-v1", dict(reward_coef=0.0, feature_updates=0, policy_kwargs=SMALL)),
}


def fingerprint(model: DiffRepSAC) -> str:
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
        env_id, kwargs = CONFIGS[name]
        model = DiffRepSAC("MlpPolicy", env_id, learning_starts=100, seed=0, **kwargs)
        model.learn(args.steps)
        obs = np.zeros((1, *model.observation_space.shape), dtype=np.float32)
        action, _ = model.predict(obs, deterministic=True)
        print(f"{name:20s} {fingerprint(model)} action={np.round(action, 6).tolist()}")


if __name__ == "__main__":
    main()
