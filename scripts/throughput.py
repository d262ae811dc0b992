"""
Throughput of DiffRepSAC against SB3 SAC, TQC and CrossQ, measured in one process, side by side.

Each algorithm (SB3 defaults, one gradient step per env step; DiffRepSAC with its library defaults or the
``--diffrep-kwargs`` given) first collects ``--warmup`` env steps, then trains for ``--steps`` env steps; the timed
phase is split into ``--rounds`` rounds that alternate between the algorithms, so that a change in machine load
hits all of them alike. Prints env steps/s per algorithm and the ratio to SAC.

    python scripts/throughput.py --envs HalfCheetah-v5 Humanoid-v5 --steps 300
    python scripts/throughput.py --envs HalfCheetah-v5 --algos diffrep_sac sac \
        --diffrep-kwargs "dict(policy_kwargs=dict(score_model='energy'))"
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import torch as th
from sb3_contrib import TQC, CrossQ
from stable_baselines3 import SAC

from sb3_diffrep import DiffRepSAC

ALGORITHMS: dict[str, type] = {"diffrep_sac": DiffRepSAC, "sac": SAC, "tqc": TQC, "crossq": CrossQ}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algos", nargs="+", default=list(ALGORITHMS), choices=list(ALGORITHMS))
    parser.add_argument("--envs", nargs="+", default=["HalfCheetah-v5"])
    parser.add_argument("--steps", type=int, default=300, help="timed env steps per algorithm")
    parser.add_argument("--warmup", type=int, default=300, help="env steps before timing (training starts at 100)")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--diffrep-kwargs", default="dict()", help="extra DiffRepSAC arguments (a Python dict)")
    parser.add_argument("--device", default="auto")
    args = parser.parse_args()
    if args.threads > 0:
        th.set_num_threads(args.threads)
    diffrep_kwargs: dict[str, Any] = eval(args.diffrep_kwargs)
    print(f"torch {th.__version__}, {th.get_num_threads()} threads, device {args.device}")
    for env_id in args.envs:
        models = {}
        for name in args.algos:
            kwargs = diffrep_kwargs if name == "diffrep_sac" else {}
            models[name] = ALGORITHMS[name]("MlpPolicy", env_id, learning_starts=100, seed=0, device=args.device, **kwargs)
            models[name].learn(args.warmup)
        elapsed = dict.fromkeys(args.algos, 0.0)
        per_round = max(args.steps // args.rounds, 1)
        for _ in range(args.rounds):
            for name, model in models.items():
                start = time.perf_counter()
                model.learn(per_round, reset_num_timesteps=False)
                elapsed[name] += time.perf_counter() - start
        speeds = {name: per_round * args.rounds / elapsed[name] for name in args.algos}
        print(f"\n{env_id}: {per_round * args.rounds} timed env steps each, {args.rounds} alternating rounds")
        print("| algorithm | env steps/s | ratio to SAC |")
        print("|---|---|---|")
        for name, speed in speeds.items():
            ratio = f"{speed / speeds['sac']:.2f}" if "sac" in speeds else "-"
            print(f"| {name} | {speed:.1f} | {ratio} |")


if __name__ == "__main__":
    main()
