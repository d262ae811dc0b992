"""
The measurement behind DiffRepSAC's library defaults (README, "Library defaults").

Trains each configuration on Pendulum-v1 for ``--steps`` env steps per seed and prints the deterministic return
over 10 evaluation episodes and the env steps/s, one row per configuration. Each run uses one torch thread; with
``--jobs 2`` two runs go side by side (one per core).

    python scripts/pendulum_defaults.py                       # all rows, 3 seeds, 8000 steps (about 45 min on 2 cores)
    python scripts/pendulum_defaults.py --configs defaults sac --seeds 0 1 2 3 4 --jobs 2
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Any

CONFIGS: dict[str, dict[str, Any]] = {
    "neurips2024_updates": dict(representation_updates=4, representation_lr=3e-3, reward_coef=0.0),
    "one_update_lr3e-3": dict(representation_updates=1, representation_lr=3e-3, reward_coef=0.0),
    "one_update_lr3e-4": dict(representation_updates=1, representation_lr=3e-4, reward_coef=0.0),
    "defaults": dict(),
    "sac": dict(),
}


def run(config: str, seed: int, steps: int) -> tuple[str, int, float, float]:
    import gymnasium as gym
    import torch as th
    from stable_baselines3 import SAC
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor

    from sb3_diffrep import DiffRepSAC

    th.set_num_threads(1)
    if config == "sac":
        model = SAC("MlpPolicy", "Pendulum-v1", seed=seed)
    else:
        model = DiffRepSAC("MlpPolicy", "Pendulum-v1", seed=seed, **CONFIGS[config])
    start = time.perf_counter()
    model.learn(steps)
    elapsed = time.perf_counter() - start
    mean_return, _ = evaluate_policy(model, Monitor(gym.make("Pendulum-v1")), n_eval_episodes=10, deterministic=True)
    return config, seed, float(mean_return), steps / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--configs", nargs="+", default=list(CONFIGS), choices=list(CONFIGS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--steps", type=int, default=8000)
    parser.add_argument("--jobs", type=int, default=1, help="runs in parallel (one torch thread each)")
    args = parser.parse_args()
    tasks = [(config, seed, args.steps) for config in args.configs for seed in args.seeds]
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        results = list(pool.map(run, *zip(*tasks, strict=True)))
    print(f"| configuration | {' | '.join(f'seed {s}' for s in args.seeds)} | env steps/s |")
    print(f"|---|{'---|' * len(args.seeds)}---|")
    for config in args.configs:
        rows = [r for r in results if r[0] == config]
        returns = " | ".join(f"{r[2]:.0f}" for r in rows)
        speeds = [r[3] for r in rows]
        print(f"| {config} | {returns} | {min(speeds):.0f}–{max(speeds):.0f} |")


if __name__ == "__main__":
    main()
