"""
Side-by-side benchmark of DiffRepSAC against SB3 SAC, TQC and CrossQ.

Every algorithm runs under the same protocol: a separate evaluation env (seeded apart from the training env),
deterministic evaluation episodes every ``--eval-freq`` env steps, the same seeds and the same env kwargs.
DiffRepSAC takes its shipped zoo entry (``zoo_hyperparams/diffrep_sac.yml``); the baselines take rl_zoo3's own
entry for the task (the entry of the newest earlier version when the zoo has none for the id: ``-v4`` for a MuJoCo
``-v5`` task, ``-v1`` for ``FetchReach-v4``; else ``default``). Entries are read by rl_zoo3's own preprocessing
(``policy``, ``normalize``, ``replay_buffer_class`` such as HER, ``env_wrapper``, ``frame_stack``, action noise,
``lin_`` schedules); the task definition (``env_kwargs``, ``frame_stack``, ``env_wrapper``) of the shipped entry
applies to every algorithm.

    python -m sb3_diffrep.benchmark --algos diffrep_sac sac --envs Pendulum-v1 --steps 5000 --seeds 3 --out bench
    python -m sb3_diffrep.benchmark --profile quick --out bench          # about an hour on a 2-core CPU
    python -m sb3_diffrep.benchmark --profile paper --out bench_paper    # the paper's protocol, for GPUs/clusters
    python -m sb3_diffrep.benchmark --throughput --envs HalfCheetah-v5 --steps 300

Outputs under ``--out``: ``runs/<env>/<algo>/seed<k>.csv`` (step, eval return mean/std, wall time, env steps/s,
peak memory, success rate), ``curves_<env>.png`` (mean ± std over seeds) and ``summary.md``: final return mean ± std, the
interquartile mean with a 95% stratified-bootstrap CI (when >= 3 seeds), the paper's statistic (per seed, the mean
of the evaluations in the last ``--window`` env steps; then mean ± std over seeds) and throughput ratios to SAC.
Runs that finished are skipped when the command is run again; a run that was interrupted restarts from scratch.
For short budgets the warm-up (``learning_starts``) of every algorithm is capped at a quarter of the run.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch as th

from sb3_diffrep.benchmark.algorithms import ALGORITHMS
from sb3_diffrep.benchmark.config import evaluate_kwargs
from sb3_diffrep.benchmark.profiles import AD_HOC_PROFILE, PROFILES
from sb3_diffrep.benchmark.runner import run_one
from sb3_diffrep.benchmark.summary import summarize
from sb3_diffrep.benchmark.throughput import throughput


def build_parser() -> argparse.ArgumentParser:
    """:return: The benchmark's command-line parser"""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--profile", choices=list(PROFILES), help="a preset of envs, steps, seeds and evaluation")
    parser.add_argument("--algos", nargs="+", choices=list(ALGORITHMS))
    parser.add_argument("--envs", nargs="+")
    parser.add_argument("--steps", type=int, help="env steps per run (overrides the profile's per-env budgets)")
    parser.add_argument("--seeds", type=int, help="number of seeds (0 .. K-1)")
    parser.add_argument("--eval-freq", type=int)
    parser.add_argument("--eval-episodes", type=int)
    parser.add_argument("--window", type=int, help="env steps of the final window of the paper's statistic")
    parser.add_argument("--out", default="benchmark_results")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--throughput", action="store_true", help="measure env steps/s side by side instead")
    parser.add_argument("--warmup", type=int, default=300, help="throughput mode: untimed env steps first")
    parser.add_argument("--rounds", type=int, default=3, help="throughput mode: alternating rounds")
    parser.add_argument(
        "--diffrep-kwargs",
        default="dict()",
        help="DiffRepSAC arguments over its YAML entry, e.g. \"dict(variant='neurips2024')\"",
    )
    parser.add_argument(
        "--diffrep-name",
        default="diffrep_sac",
        help="label of the DiffRepSAC runs (results folder, tables, plots); finished runs of a label are not rerun, so "
        "give each --diffrep-kwargs its own label",
    )
    parser.add_argument(
        "--baseline-kwargs",
        default="dict()",
        help="arguments over the baselines' YAML entries, e.g. DiffRepSAC's SAC loop: "
        "\"dict(ent_coef='auto_0.1', target_update_interval=2, learning_starts=25000)\"",
    )
    parser.add_argument("--baseline-suffix", default="", help="appended to the baselines' labels (e.g. _loop2024)")
    return parser


def main(argv: list[str] | None = None) -> None:
    """
    ``python -m sb3_diffrep.benchmark [options]`` (see the module docstring).

    :param argv: Command line without the program name (default: ``sys.argv[1:]``)
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.threads > 0:
        th.set_num_threads(args.threads)

    if args.throughput:
        print(
            throughput(
                args.algos or list(ALGORITHMS),
                args.envs or ["HalfCheetah-v5"],
                args.steps or 300,
                args.warmup,
                args.rounds,
                evaluate_kwargs(args.diffrep_kwargs),
            )
        )
        return

    profile = PROFILES[args.profile] if args.profile else AD_HOC_PROFILE
    envs = {env: args.steps or profile.envs.get(env, 100_000) for env in (args.envs or list(profile.envs))}
    if not envs:
        parser.error("give --envs or --profile")
    algos = args.algos or list(profile.algos)
    labels = {args.diffrep_name if algo == "diffrep_sac" else algo + args.baseline_suffix: algo for algo in algos}
    if len(labels) < len(algos):
        parser.error(f"--diffrep-name {args.diffrep_name!r} is also the label of a baseline")
    overrides = {"diffrep_sac": evaluate_kwargs(args.diffrep_kwargs)}
    baseline_overrides = evaluate_kwargs(args.baseline_kwargs)
    seeds = range(args.seeds if args.seeds is not None else profile.seeds)
    eval_freq = args.eval_freq or profile.eval_freq
    out = Path(args.out)
    tasks = [(env, label, seed) for env in envs for label in labels for seed in seeds]
    from tqdm.rich import tqdm

    with tqdm(total=len(tasks), desc="runs") as progress:
        for env_id, label, seed in tasks:
            csv_path = out / "runs" / env_id / label / f"seed{seed}.csv"
            if not csv_path.with_suffix(".done").exists():  # finished runs are skipped; partial ones start over
                algo = labels[label]
                run_one(
                    algo,
                    env_id,
                    seed,
                    envs[env_id],
                    eval_freq,
                    args.eval_episodes or profile.eval_episodes,
                    csv_path,
                    overrides=overrides.get(algo, baseline_overrides),
                )
            progress.update(1)
    print(summarize(out, list(envs), list(labels), args.window or profile.window))
