"""
Long-run check: train DiffRepSAC (library defaults, non-finite checks on) on a MuJoCo task for a long budget and
report that no loss went non-finite and how the feature norm ‖ψ‖ and the losses evolved.

    python scripts/long_run.py --env Hopper-v5 --steps 100000 --out runs/long_hopper

Writes ``progress.csv`` (SB3's logger, every ``--log-every`` steps) and ``evaluations.npz`` to ``--out``, and prints
a table of ψ-norm, score loss, critic loss and evaluation return at each log point.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pandas as pd
import torch as th
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback
from stable_baselines3.common.logger import configure
from stable_baselines3.common.monitor import Monitor

from sb3_diffrep import DiffRepSAC


class DumpEvery(BaseCallback):
    """Write the logger's current values every ``every`` env steps."""

    def __init__(self, every: int) -> None:
        super().__init__()
        self.every = every

    def _on_step(self) -> bool:
        if self.num_timesteps % self.every == 0:
            self.logger.record("time/total_timesteps", self.num_timesteps)
            self.logger.dump(self.num_timesteps)
        return True


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="Hopper-v5")
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--learning-starts", type=int, default=10_000, help="the zoo's SAC MuJoCo warm-up")
    parser.add_argument("--eval-freq", type=int, default=10_000)
    parser.add_argument("--log-every", type=int, default=5_000, help="env steps between logger dumps")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", default="runs/long_run")
    args = parser.parse_args()

    th.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    env = gym.make(args.env)
    model = DiffRepSAC("MlpPolicy", env, learning_starts=args.learning_starts, buffer_size=args.steps, seed=args.seed)
    model.set_logger(configure(str(out), ["csv"]))
    eval_callback = EvalCallback(Monitor(gym.make(args.env)), eval_freq=args.eval_freq, n_eval_episodes=5, log_path=str(out))

    model.learn(args.steps, callback=[eval_callback, DumpEvery(args.log_every)], log_interval=None)  # type: ignore[arg-type]

    progress = pd.read_csv(out / "progress.csv")
    columns = ["time/total_timesteps", "train/psi_norm", "train/score_loss", "train/reward_loss", "train/critic_loss"]
    columns += [c for c in ["eval/mean_reward"] if c in progress]
    table = progress[[c for c in columns if c in progress]].dropna(subset=["train/psi_norm"])
    print(table.to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    finite = all(math.isfinite(v) for c in columns[1:] if c in table for v in table[c].dropna())
    evaluations = np.load(out / "evaluations.npz")
    print(f"\nall logged losses finite: {finite}; check_finite was on, so a non-finite loss would have stopped the run")
    print(f"eval returns (mean of 5 episodes) at {evaluations['timesteps'].tolist()}:")
    print(np.round(evaluations["results"].mean(axis=1), 1).tolist())


if __name__ == "__main__":
    main()
