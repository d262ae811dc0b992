"""
Time per gradient step of DiffRepSAC's CnnPolicy on 84×84×3 images with the actor's own CNN and with ψ's CNN shared
(``share_features_extractor=True``), alternating in rounds in one process (README, "Observations").

    python scripts/shared_extractor_cost.py --rounds 5
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch as th
from stable_baselines3.common.envs import FakeImageEnv

from sb3_diffrep import DiffRepSAC


def build(share: bool) -> DiffRepSAC:
    env = FakeImageEnv(screen_height=84, screen_width=84, n_channels=3, discrete=False)
    env.observation_space.seed(0)
    model = DiffRepSAC(
        "CnnPolicy",
        env,
        buffer_size=400,
        learning_starts=300,
        batch_size=64,
        seed=0,
        policy_kwargs=dict(share_features_extractor=share),
    )
    model.learn(300)  # fills the buffer; no gradient step yet
    model.train(gradient_steps=2, batch_size=64)  # warm-up
    return model


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--steps", type=int, default=20, help="gradient steps per round")
    args = parser.parse_args()
    th.set_num_threads(1)
    models = {share: build(share) for share in (False, True)}
    for share, model in models.items():
        actor_parameters = sum(p.numel() for group in model.actor.optimizer.param_groups for p in group["params"])
        policy_parameters = sum(p.numel() for p in model.policy.parameters())
        print(f"share={share}: policy parameters {policy_parameters}, actor optimizer {actor_parameters}")
    times: dict[bool, list[float]] = {False: [], True: []}
    for _ in range(args.rounds):
        for share, model in models.items():
            start = time.perf_counter()
            model.train(gradient_steps=args.steps, batch_size=64)
            times[share].append((time.perf_counter() - start) / args.steps * 1e3)
    for share, values in times.items():
        print(f"share={share}: median {statistics.median(values):.1f} ms/gradient step {[round(v, 1) for v in values]}")
    print(f"saved: {1 - statistics.median(times[True]) / statistics.median(times[False]):.1%}")


if __name__ == "__main__":
    main()
