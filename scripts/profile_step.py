"""
Time one gradient step (``model.train(gradient_steps=1)``, batch 256) of DiffRepSAC configurations against SB3 SAC,
or of DiffRepCrossQ configurations against sb3-contrib's CrossQ (``--algo diffrep_crossq``), alternating in rounds in
one process; or count their floating-point operations (``--flops``), which does not depend on how busy the machine is.
Used for docs/perf-notes.md.

    python scripts/profile_step.py --env HalfCheetah-v5 --configs "dict()" "dict(policy_kwargs=dict(score_model='energy'))"
    python scripts/profile_step.py --algo diffrep_crossq --flops --configs "dict()" "dict(representation_interval=3)"
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
import torch as th
from sb3_contrib import CrossQ
from stable_baselines3 import SAC

import sb3_diffrep.envs  # noqa: F401  (registers SlimHumanoid-v5)
from sb3_diffrep import DiffRepCrossQ, DiffRepSAC

# algorithm → (its class, the baseline it is measured against)
ALGORITHMS = {"diffrep_sac": (DiffRepSAC, SAC), "diffrep_crossq": (DiffRepCrossQ, CrossQ)}


def build(cls: type, env_id: str, kwargs: dict, seed: int = 0):
    env = gym.make(env_id)
    model = cls("MlpPolicy", env, learning_starts=0, batch_size=256, seed=seed, verbose=0, **kwargs)
    # Fill the buffer with random transitions, then build the logger through a tiny learn() call.
    model.learning_starts = 2000
    model.learn(2000)
    return model


def compile_modules(model: DiffRepSAC) -> None:
    """``nn.Module.compile()`` of ψ's MLP, the Q heads, the reward head and the actor's MLP (docs/perf-notes.md, #7)."""
    modules = [model.representation.psi.net, *model.critic.q_networks, model.representation.reward_head, model.actor.latent_pi]
    for module in modules:
        if module is not None:
            module.compile(dynamic=False)


def count_flops(model, steps: int = 2) -> float:
    """
    :param steps: Gradient steps to count over (2 covers both kinds of step of ``representation_interval=2``; 6 covers
        CrossQ's ``policy_delay=3`` as well)
    :return: Floating-point operations per gradient step (torch's FlopCounterMode: matmuls and convolutions), in MFLOP
    """
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        model.train(gradient_steps=steps, batch_size=256)
    return counter.get_total_flops() / 1e6 / steps


def time_steps(model, n: int) -> float:
    start = time.perf_counter()
    model.train(gradient_steps=n, batch_size=256)
    return (time.perf_counter() - start) / n * 1000.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="HalfCheetah-v5")
    parser.add_argument("--algo", choices=sorted(ALGORITHMS), default="diffrep_sac", help="baseline: SAC or CrossQ")
    parser.add_argument("--configs", nargs="+", default=["dict()"], help="keyword arguments of --algo, one dict each")
    parser.add_argument("--steps", type=int, default=100, help="gradient steps per round")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--no-sac", action="store_true", help="leave the baseline (SAC or CrossQ) out")
    parser.add_argument("--compile", action="store_true", help="also time each config with compile_modules() applied")
    parser.add_argument("--flops", action="store_true", help="print each config's MFLOP per gradient step instead of timing")
    parser.add_argument("--flops-steps", type=int, default=6, help="gradient steps the FLOP count averages over")
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    cls, baseline_cls = ALGORITHMS[args.algo]
    baseline = baseline_cls.__name__.lower()
    names = ([] if args.no_sac else [baseline]) + args.configs
    models = {}
    for name in names:
        models[name] = build(baseline_cls, args.env, {}) if name == baseline else build(cls, args.env, eval(name))
    if args.compile:
        for name in args.configs:
            models[f"{name} compiled"] = build(cls, args.env, eval(name))
            compile_modules(models[f"{name} compiled"])
        names = list(models)
    if args.flops:
        reference = None
        for name, model in models.items():
            time_steps(model, 2)
            flops = count_flops(model, args.flops_steps)
            reference = flops if name == baseline else reference
            ratio = f"  {flops / reference:.2f}x {baseline_cls.__name__}'s" if reference and name != baseline else ""
            print(f"{flops:8.1f} MFLOP/gradient step  {name}{ratio}")
        return
    times: dict[str, list[float]] = {name: [] for name in names}
    for model in models.values():
        time_steps(model, 10)  # warm-up
    for _ in range(args.rounds):
        for name, model in models.items():
            times[name].append(time_steps(model, args.steps))
    reference = np.median(times[baseline]) if baseline in times else None
    for name in names:
        median = float(np.median(times[name]))
        ratio = f"  {reference / median:.2f}x {baseline_cls.__name__}'s step rate" if reference else ""
        print(f"{median:8.2f} ms/gradient step  {name}{ratio}")


if __name__ == "__main__":
    main()
