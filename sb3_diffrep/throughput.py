"""
Env steps/s of the algorithms side by side in one process (``python -m sb3_diffrep.throughput``): the speed ratios of
``docs/perf-notes.md``, measured in alternating rounds so that a busy machine slows every algorithm alike.

    python -m sb3_diffrep.throughput --envs HalfCheetah-v5 Humanoid-v5 --steps 300 --threads 1 --algos diffrep_sac sac
    python -m sb3_diffrep.throughput --algos diffrep_sac sac --compare "interval2=dict(representation_interval=2)"
"""

from __future__ import annotations

import argparse
import re
import time
from typing import Any

import torch as th

from sb3_diffrep.benchmark.config import evaluate_kwargs
from sb3_diffrep.registry import ALGORITHMS


def throughput(
    algos: list[str],
    envs: list[str],
    steps: int,
    warmup: int,
    rounds: int,
    diffrep_kwargs: dict[str, Any],
    compare: dict[str, dict[str, Any]] | None = None,
) -> str:
    """
    Env steps/s of each algorithm (SB3 defaults, one gradient step per env step) in one process: after ``warmup``
    steps, ``steps`` timed steps split into ``rounds`` rounds that alternate between the algorithms (and the
    DiffRepSAC configurations of ``compare``).

    :param algos: Algorithm names
    :param envs: Gymnasium ids
    :param steps: Timed env steps per algorithm
    :param warmup: Untimed env steps first
    :param rounds: Alternating rounds
    :param diffrep_kwargs: DiffRepSAC arguments
    :param compare: More DiffRepSAC configurations, label → arguments, timed in the same rounds
    :return: A markdown table per env
    """
    # label → (class, constructor arguments)
    configs = {name: (ALGORITHMS[name], diffrep_kwargs if name == "diffrep_sac" else {}) for name in algos}
    for label, kwargs in (compare or {}).items():
        if label in configs:
            raise ValueError(f"--compare label {label!r} is already an algorithm of the run: choose another")
        configs[label] = (ALGORITHMS["diffrep_sac"], kwargs)
    lines = [f"torch {th.__version__}, {th.get_num_threads()} threads"]
    for env_id in envs:
        models = {}
        for name, (algorithm, kwargs) in configs.items():
            models[name] = algorithm("MlpPolicy", env_id, learning_starts=100, seed=0, **kwargs)
            models[name].learn(warmup)
        elapsed = dict.fromkeys(models, 0.0)
        per_round = max(steps // rounds, 1)
        for _ in range(rounds):
            for name, model in models.items():
                start = time.perf_counter()
                model.learn(per_round, reset_num_timesteps=False)
                elapsed[name] += time.perf_counter() - start
        speeds = {name: per_round * rounds / elapsed[name] for name in models}
        lines += ["", f"{env_id}: {per_round * rounds} timed env steps each, {rounds} alternating rounds", ""]
        lines += ["| algorithm | env steps/s | ratio to SAC |", "|---|---|---|"]
        for name, speed in speeds.items():
            ratio = f"{speed / speeds['sac']:.2f}" if "sac" in speeds else "–"
            lines.append(f"| {name} | {speed:.1f} | {ratio} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    """
    ``python -m sb3_diffrep.throughput [options]`` (see the module docstring).

    :param argv: Command line without the program name (default: ``sys.argv[1:]``)
    """
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algos", nargs="+", choices=list(ALGORITHMS), default=list(ALGORITHMS))
    parser.add_argument("--envs", nargs="+", default=["HalfCheetah-v5"])
    parser.add_argument("--steps", type=int, default=300, help="timed env steps per algorithm")
    parser.add_argument("--warmup", type=int, default=300, help="untimed env steps first")
    parser.add_argument("--rounds", type=int, default=3, help="alternating rounds")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument(
        "--diffrep-kwargs", default="dict()", help="DiffRepSAC arguments, e.g. \"dict(variant='neurips2024')\""
    )
    parser.add_argument(
        "--compare",
        nargs="+",
        default=[],
        metavar="LABEL=KWARGS",
        help='more DiffRepSAC configurations timed in the same rounds, e.g. "interval2=dict(representation_interval=2)"',
    )
    args = parser.parse_args(argv)
    if args.threads > 0:
        th.set_num_threads(args.threads)
    compare = {}
    for item in args.compare:
        match = re.fullmatch(r"([A-Za-z_][\w.-]*)=(.+)", item)
        if match is None:
            parser.error(f"--compare takes LABEL=KWARGS items (a label, then a dict), got {item!r}")
        compare[match[1]] = evaluate_kwargs(match[2])
    print(
        throughput(args.algos, args.envs, args.steps, args.warmup, args.rounds, evaluate_kwargs(args.diffrep_kwargs), compare)
    )


if __name__ == "__main__":
    main()
