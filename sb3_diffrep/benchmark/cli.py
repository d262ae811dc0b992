"""
Side-by-side benchmark of the Diff-SR algorithms against SB3 SAC, TD3, TQC and CrossQ (and RecurrentPPO on POMDPs).

Every algorithm runs under one protocol: a separate evaluation env (seeded apart), deterministic evaluation episodes
every ``--eval-freq`` env steps and at the last step, the same seeds and the same task definition (``env_kwargs``,
``frame_stack``, ``env_wrapper`` of the shipped ``diffrep_sac`` entry). The Diff-SR algorithms take their shipped zoo
entries, the baselines rl_zoo3's (the newest earlier version's for a ``-v5`` task), read by rl_zoo3's own preprocessing.

    python -m sb3_diffrep.benchmark --algos diffrep_sac sac --envs Pendulum-v1 --steps 5000 --seeds 3 --out bench
    python -m sb3_diffrep.benchmark --profile quick --out bench          # about an hour on a 2-core CPU
    python -m sb3_diffrep.benchmark --profile standard --jobs 2 --out docs/results/standard   # MuJoCo suite
    python -m sb3_diffrep.benchmark --profile pomdp --seed 1 --out bench_pomdp   # only seed 1 (split a campaign)
    python -m sb3_diffrep.benchmark --profile standard --executor dask --scheduler tcp://10.0.0.5:8786 \
        --checkpoint-dir /shared/checkpoints --device cuda --out /shared/bench   # on a running dask cluster
    python -m sb3_diffrep.benchmark --profile pomdp --summarize --out bench_pomdp --reference docs/results/standard
    python -m sb3_diffrep.benchmark --throughput --envs HalfCheetah-v5 --steps 300

A run is filed by its settings: ``<out>/runs/<env>/<label>@<digest8>/seed<k>.{csv,json,done}``
(:mod:`~sb3_diffrep.benchmark.spec`), so a label whose meaning changes never mixes with its runs on record. Finished
runs are skipped when a command is run again; an interrupted run (even by ``kill -9``) continues from its last
checkpoint (every ``--checkpoint-freq`` env steps, in ``--checkpoint-dir``) and writes the evaluations of an
uninterrupted run. ``--seed S [S ...]`` runs exactly those seeds (``--seeds K``: ``0 .. K-1``); options are never
abbreviated. A campaign ends with ``summary.md`` and the curves of ``--out``; ``--summarize`` writes them from the runs
on disk alone (:mod:`~sb3_diffrep.benchmark.summary`).
"""

from __future__ import annotations

import argparse
import re
import dataclasses
from pathlib import Path

import torch as th

from sb3_diffrep.registry import ALGORITHMS
from sb3_diffrep.benchmark.config import evaluate_kwargs
from sb3_diffrep.benchmark.profiles import AD_HOC_PROFILE, PROFILES, Label, Profile
from sb3_diffrep.benchmark.executors import EXECUTORS, DaskExecutor, Executor, InProcessExecutor, ProcessPoolExecutor, run_all
from sb3_diffrep.benchmark.spec import RunSpec, run_settings
from sb3_diffrep.benchmark.summary import envs_on_record, summarize
from sb3_diffrep.benchmark.throughput import throughput

#: Budget of an env that is not in the profile, when --steps is not given.
_DEFAULT_STEPS = 100_000


def build_parser() -> argparse.ArgumentParser:
    """:return: The command-line parser of the benchmark"""
    # No abbreviations: `--seed 1` must not be read as `--seeds 1`.
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter, allow_abbrev=False
    )
    parser.add_argument("--profile", choices=list(PROFILES), help="a preset of envs, labels, budgets, seeds and evaluation")
    parser.add_argument("--algos", nargs="+", choices=list(ALGORITHMS), help="algorithms, each with its own zoo entry")
    labels = sorted({name for profile in PROFILES.values() for name in profile.labels or {}})
    parser.add_argument("--labels", nargs="+", choices=labels, help="a subset of the profile's labels (--profile standard)")
    parser.add_argument("--envs", nargs="+")
    parser.add_argument("--steps", type=int, help="env steps per run (overrides the profile's budgets)")
    parser.add_argument("--seeds", type=int, help="number of seeds (0 .. K-1)")
    parser.add_argument(
        "--seed", type=int, nargs="+", metavar="S", help="exactly these seeds (a campaign split across machines)"
    )
    parser.add_argument(
        "--summarize", action="store_true", help="write summary.md and the curves of --out from the runs on disk; nothing runs"
    )
    parser.add_argument(
        "--reference",
        type=Path,
        metavar="DIR",
        help="results folder of the fully observed tasks (e.g. docs/results/standard): the summary adds the price of "
        "partial observability of the -MaskedVel-v5 tasks",
    )
    parser.add_argument("--eval-freq", type=int)
    parser.add_argument("--eval-episodes", type=int)
    parser.add_argument("--window", type=int, help="env steps of the final window of the paper's statistic")
    parser.add_argument("--out", default="benchmark_results")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default; with --jobs > 1: 1)")
    parser.add_argument("--jobs", type=int, default=1, help="runs at a time, each in its own worker process")
    parser.add_argument(
        "--executor",
        choices=EXECUTORS,
        default="process",
        help="process: the standard library's process pool (--jobs > 1; --jobs 1 runs here); dask: dask.distributed, a "
        "LocalCluster of --jobs workers on 127.0.0.1 or the cluster at --scheduler (the [cluster] extra)",
    )
    parser.add_argument("--scheduler", help="with --executor dask: the address (or scheduler file) of a running cluster")
    parser.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto", help="torch device of every run")
    parser.add_argument("--checkpoint-freq", type=int, default=5000, help="env steps between run checkpoints (0: none)")
    parser.add_argument("--checkpoint-dir", help="folder of the run checkpoints (default: <out>/checkpoints)")
    _add_mode_arguments(parser)
    return parser


def _add_mode_arguments(parser: argparse.ArgumentParser) -> None:
    """The arguments of the modes other than running a campaign: throughput and ad-hoc labels."""
    parser.add_argument("--throughput", action="store_true", help="measure env steps/s side by side instead")
    parser.add_argument("--warmup", type=int, default=300, help="throughput mode: untimed env steps first")
    parser.add_argument("--rounds", type=int, default=3, help="throughput mode: alternating rounds")
    parser.add_argument(
        "--compare",
        nargs="+",
        default=[],
        metavar="LABEL=KWARGS",
        help="throughput mode: more DiffRepSAC configurations timed in the same rounds, e.g. "
        '"interval2=dict(representation_interval=2)"',
    )
    parser.add_argument(
        "--diffrep-kwargs",
        default="dict()",
        help="DiffRepSAC arguments over its YAML entry, e.g. \"dict(variant='neurips2024')\"",
    )
    parser.add_argument(
        "--diffrep-drop",
        nargs="+",
        default=[],
        metavar="KEY",
        help="DiffRepSAC arguments removed from its YAML entry, so that the library default applies, e.g. "
        "critic_trains_psi (set by the shipped MuJoCo entries that carry [bench])",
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
        help="arguments over the baselines' YAML entries, e.g. the 2024 reference code's SAC loop: "
        "\"dict(ent_coef='auto_0.1', target_update_interval=2, learning_starts=25000)\"",
    )
    parser.add_argument("--baseline-suffix", default="", help="appended to the baselines' labels (e.g. _loop2024)")


def select_labels(args: argparse.Namespace, profile: Profile, parser: argparse.ArgumentParser) -> dict[str, Label]:
    """
    :return: Run label → what it trains: the profile's labels (``--labels`` picks some), or one label per algorithm
        of ``--algos`` (default: the profile's ``algos``) named by ``--diffrep-name``/``--baseline-suffix``; the
        ``--diffrep-kwargs``/``--baseline-kwargs`` go over the DiffRepSAC/other labels' entries, and
        ``--diffrep-drop`` removes arguments from the DiffRepSAC labels' entries
    """
    diffrep, baseline = evaluate_kwargs(args.diffrep_kwargs), evaluate_kwargs(args.baseline_kwargs)
    if profile.labels is not None and not args.algos:
        if args.diffrep_name != "diffrep_sac" or args.baseline_suffix:
            parser.error(f"--profile {args.profile} names its labels: --diffrep-name/--baseline-suffix go with --algos")
        unknown = set(args.labels or ()) - set(profile.labels)
        if unknown:
            parser.error(f"--profile {args.profile} has no labels {sorted(unknown)}")
        chosen = {name: profile.labels[name] for name in args.labels or profile.labels}
    elif args.labels:
        parser.error("--labels selects among a profile's labels (--profile standard), not with --algos")
    else:
        algos = args.algos or list(profile.algos)
        chosen = {
            args.diffrep_name if algo == "diffrep_sac" else algo + args.baseline_suffix: Label(
                algo, overrides=profile.algo_overrides.get(algo, {})
            )
            for algo in algos
        }
        if len(chosen) < len(algos):
            parser.error(f"--diffrep-name {args.diffrep_name!r} is also the label of a baseline")
    drop = tuple(args.diffrep_drop)
    return {
        name: (
            dataclasses.replace(
                label, drop_keys=tuple(dict.fromkeys(label.drop_keys + drop)), overrides={**label.overrides, **diffrep}
            )
            if label.algo == "diffrep_sac"
            else dataclasses.replace(label, overrides={**label.overrides, **baseline})
        )
        for name, label in chosen.items()
    }


def plan_runs(args: argparse.Namespace, profile: Profile, labels: dict[str, Label]) -> list[RunSpec]:
    """
    :return: The runs: every (env, label, seed) the profile runs (an env given with ``--envs`` that is not in the
        profile runs every label), with the profile's budget of (env, label) unless ``--steps`` is given; the settings
        of each (env, label) are prepared once (its envs made and closed)
    :raises SystemExit: If a label cannot be prepared on an env (naming both and why)
    """
    out, checkpoints = Path(args.out), checkpoint_root(args)
    specs = []
    for env_id in args.envs or list(profile.envs):
        for name, label in labels.items():
            budget = args.steps or (profile.budget(name, env_id) if env_id in profile.envs else _DEFAULT_STEPS)
            if budget is None:
                continue
            try:
                settings = run_settings(label, env_id, budget)
            except Exception as error:
                raise SystemExit(f"{name} on {env_id}: cannot be prepared ({type(error).__name__}: {error})") from error
            evaluation = (args.eval_freq or profile.eval_freq, args.eval_episodes or profile.eval_episodes)
            specs += [
                RunSpec(
                    name,
                    label,
                    env_id,
                    seed,
                    budget,
                    *evaluation,
                    settings,
                    out,
                    checkpoints,
                    args.checkpoint_freq,
                    args.device,
                )
                for seed in seeds(args, profile)
            ]
    return specs


def seeds(args: argparse.Namespace, profile: Profile) -> list[int]:
    """:return: the seeds of ``--seed``, else ``0 .. K-1`` with K from ``--seeds`` or the profile"""
    if args.seed:
        return list(dict.fromkeys(args.seed))
    return list(range(args.seeds if args.seeds is not None else profile.seeds))


def checkpoint_root(args: argparse.Namespace) -> Path:
    """:return: The folder of the run checkpoints: ``--checkpoint-dir``, default ``<out>/checkpoints``"""
    return Path(args.checkpoint_dir) if args.checkpoint_dir else Path(args.out) / "checkpoints"


def make_executor(args: argparse.Namespace, parser: argparse.ArgumentParser) -> Executor:
    """:return: The executor that ``--executor``, ``--scheduler``, ``--jobs`` and ``--threads`` choose"""
    if args.jobs < 1:
        parser.error(f"--jobs must be >= 1, got {args.jobs}")
    if args.executor == "dask":
        return DaskExecutor(args.jobs, args.threads or 1, args.scheduler)
    if args.scheduler is not None:
        parser.error("--scheduler goes with --executor dask")
    return ProcessPoolExecutor(args.jobs, args.threads or 1) if args.jobs > 1 else InProcessExecutor()


def main(argv: list[str] | None = None) -> None:
    """
    ``python -m sb3_diffrep.benchmark [options]`` (see the module docstring).

    :param argv: Command line without the program name (default: ``sys.argv[1:]``)
    :raises SystemExit: After the summary, if runs failed; before any run, if runs on record were made with other
        settings than their label's now (:func:`~sb3_diffrep.benchmark.scheduler.check_recorded_settings`)
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.threads > 0:
        th.set_num_threads(args.threads)
    if args.throughput:
        algos = args.algos or list(ALGORITHMS)
        steps = args.steps or 300
        compare = {}
        for item in args.compare:
            match = re.fullmatch(r"([A-Za-z_][\w.-]*)=(.+)", item)
            if match is None:
                parser.error(f"--compare takes LABEL=KWARGS items (a label, then a dict), got {item!r}")
            compare[match[1]] = evaluate_kwargs(match[2])
        envs = args.envs or ["HalfCheetah-v5"]
        print(throughput(algos, envs, steps, args.warmup, args.rounds, evaluate_kwargs(args.diffrep_kwargs), compare))
        return
    profile = PROFILES[args.profile] if args.profile else AD_HOC_PROFILE
    if args.seed is not None and args.seeds is not None:
        parser.error("give --seed S [S ...] (these seeds) or --seeds K (0 .. K-1), not both")
    if args.seed is not None and any(seed < 0 for seed in args.seed):
        parser.error(f"--seed takes seeds >= 0, got {args.seed}")
    if args.summarize:
        out = Path(args.out)
        envs = [env for env in envs_on_record(out, [], list(profile.envs)) if not args.envs or env in args.envs]
        if not envs:
            parser.error(f"--summarize: no runs under {out / 'runs'}")
        summarize(out, envs, list(profile.labels or profile.algos), args.window or profile.window, args.reference)
        print(f"wrote {out / 'summary.md'} and the curves of {len(envs)} env(s) from the runs on disk")
        return
    if not (args.envs or profile.envs):
        parser.error("give --envs or --profile")
    labels = select_labels(args, profile, parser)
    specs = plan_runs(args, profile, labels)
    problems = run_all(specs, make_executor(args, parser))
    # Every env and label on record in the folder, the profile's in its order: a command on a subset keeps the rest.
    envs = envs_on_record(Path(args.out), [spec.env_id for spec in specs], list(profile.envs))
    print(
        summarize(
            Path(args.out),
            envs,
            list(dict.fromkeys([*(profile.labels or {}), *labels])),
            args.window or profile.window,
            args.reference,
        )
    )
    if problems:
        raise SystemExit(f"{len(problems)} run(s) did not finish:\n" + "\n".join(problems))
