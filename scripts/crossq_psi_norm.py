"""
Where DiffRepCrossQ batch-renormalises: inside the Q heads only (``psi_batch_norm=False``) or also ψ's output
(``psi_batch_norm=True``); and the cheapest lever, ψ pre-trained by score matching on the warm-up transitions
(``representation_pretrain_steps``). Trains each configuration on Pendulum-v1 with the shipped zoo entry's settings
(CrossQ's zoo entry: ``policy_delay=2``, ``net_arch=[256, 256]``) and prints the final deterministic evaluation
return; sb3-contrib's CrossQ with the same entry is the reference. One torch thread.

    OMP_NUM_THREADS=1 python scripts/crossq_psi_norm.py --steps 5000 --seeds 2

Measured (December 2026, 2-core CPU shared with two benchmark runs; mean of 10 deterministic episodes at 5 000 steps):

    crossq                   mean   -144.0  per seed [-133.2, -154.7]
    brn-heads                mean   -146.4  per seed [-136.3, -156.5]
    brn-psi                  mean   -150.0  per seed [-133.2, -166.8]
    brn-heads+pretrain1000   mean   -147.2  per seed [-135.9, -158.5]

All four solve the task; the differences are within the seed spread, so the default (``psi_batch_norm=False``, no
pre-training) is the simpler configuration. A harder task is needed to tell them apart.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np
import torch as th
from sb3_contrib import CrossQ
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_diffrep import DiffRepCrossQ

ENTRY: dict[str, Any] = dict(policy_delay=2, policy_kwargs=dict(net_arch=[256, 256]))

#: name → (algorithm, extra constructor arguments over ENTRY)
CONFIGS: dict[str, tuple[type, dict[str, Any]]] = {
    "crossq": (CrossQ, {}),
    "brn-heads": (DiffRepCrossQ, {}),
    "brn-psi": (DiffRepCrossQ, dict(policy_kwargs=dict(psi_batch_norm=True))),
    "brn-heads+pretrain1000": (DiffRepCrossQ, dict(representation_pretrain_steps=1000)),
}


def run(name: str, seed: int, steps: int, episodes: int) -> tuple[float, float]:
    algorithm, extra = CONFIGS[name]
    kwargs = {**ENTRY, **extra, "policy_kwargs": {**ENTRY["policy_kwargs"], **extra.get("policy_kwargs", {})}}
    if algorithm is CrossQ:
        kwargs["policy_kwargs"].pop("psi_batch_norm", None)
    model = algorithm("MlpPolicy", "Pendulum-v1", seed=seed, **kwargs)
    start = time.time()
    model.learn(steps)
    mean, _ = evaluate_policy(model, model.get_env(), n_eval_episodes=episodes, deterministic=True)
    return float(mean), time.time() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--configs", nargs="+", choices=list(CONFIGS), default=list(CONFIGS))
    args = parser.parse_args()
    th.set_num_threads(1)
    results: dict[str, list[float]] = {name: [] for name in args.configs}
    for seed in range(args.seeds):
        for name in args.configs:
            mean, seconds = run(name, seed, args.steps, args.episodes)
            results[name].append(mean)
            print(f"{name:24s} seed {seed}: final deterministic return {mean:8.1f} ({seconds:.0f} s)", flush=True)
    print(f"\nPendulum-v1, {args.steps} steps, {args.episodes} deterministic episodes, seeds 0..{args.seeds - 1}:")
    for name, values in results.items():
        print(f"{name:24s} mean {np.mean(values):8.1f}  per seed {[round(v, 1) for v in values]}")


if __name__ == "__main__":
    main()
