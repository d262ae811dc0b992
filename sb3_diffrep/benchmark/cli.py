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
import dataclasses
from functools import partial
from pathlib import Path
from collections.abc import Callable
from typing import Any

import torch as th

from sb3_diffrep.benchmark.config import evaluate_kwargs
from sb3_diffrep.benchmark.executors import EXECUTORS, DaskExecutor, Executor, InProcessExecutor, ProcessPoolExecutor, run_all
from sb3_diffrep.benchmark.profiles import AD_HOC_PROFILE, PROFILES, Label, Profile, load_profiles
from sb3_diffrep.benchmark.spec import RunSpec, run_settings
from sb3_diffrep.benchmark.summary import envs_on_record, summarize
from sb3_diffrep.registry import ALGORITHMS

#: Budget of an env that is not in the profile, when --steps is not given.
_DEFAULT_STEPS = 100_000


def _count(minimum: int) -> Callable[[str], int]:
    """:return: An argparse ``type``: an int ``>= minimum``, or an error that says so"""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an int >= {minimum}, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"expected an int >= {minimum}, got {value}")
        return value

    return parse


#: The options: flag → ``add_argument`` keywords.
_OPTIONS: dict[str, dict[str, Any]] = {
    "--profile": dict(help=f"a campaign: envs, labels, budgets, seeds, evaluation (shipped: {', '.join(PROFILES)})"),
    "--profile-file": dict(type=Path, help="a profiles file of your own (the form of sb3_diffrep/benchmark/profiles.yml)"),
    "--algos": dict(nargs="+", choices=list(ALGORITHMS), help="algorithms, each with its own zoo entry (ad-hoc labels)"),
    "--labels": dict(nargs="+", help="a subset of the profile's labels (--profile standard)"),
    "--envs": dict(nargs="+"),
    "--steps": dict(type=_count(1), help="env steps per run (overrides the profile's budgets)"),
    "--seeds": dict(type=_count(1), help="number of seeds (0 .. K-1)"),
    "--seed": dict(type=_count(0), nargs="+", metavar="S", help="exactly these seeds (a campaign split across machines)"),
    "--summarize": dict(action="store_true", help="write summary.md, overview.md and the figures of --out from its runs only"),
    "--reference": dict(
        type=Path, metavar="DIR", help="fully observed tasks' results: the summary adds the price of partial observability"
    ),
    "--eval-freq": dict(type=_count(1)),
    "--eval-episodes": dict(type=_count(1)),
    "--window": dict(type=_count(1), help="env steps of the final window of the paper's statistic"),
    "--out": dict(default="benchmark_results"),
    "--threads": dict(type=_count(0), default=0, help="torch threads (0: torch's default; in worker processes: 1)"),
    "--jobs": dict(type=_count(1), default=1, help="runs at a time, each in its own worker process"),
    "--executor": dict(
        choices=EXECUTORS,
        default="process",
        help="process: the standard library's process pool (--jobs > 1); dask: dask.distributed, a LocalCluster of "
        "--jobs workers on 127.0.0.1 or the cluster at --scheduler (the [cluster] extra)",
    ),
    "--scheduler": dict(help="with --executor dask: the address (or scheduler file) of a running cluster"),
    "--device": dict(choices=("auto", "cpu", "cuda"), default="auto", help="torch device of every run"),
    "--checkpoint-freq": dict(type=_count(0), default=5000, help="env steps between run checkpoints (0: none)"),
    "--checkpoint-dir": dict(help="folder of the run checkpoints (default: <out>/checkpoints)"),
    # Ad-hoc labels (--algos): their names and their arguments over the entries.
    "--diffrep-kwargs": dict(
        default="dict()", help="DiffRepSAC arguments over its entry, e.g. \"dict(variant='neurips2024')\""
    ),
    "--diffrep-drop": dict(
        nargs="+", default=[], metavar="KEY", help="DiffRepSAC arguments removed from its entry (the library default applies)"
    ),
    "--diffrep-name": dict(default="diffrep_sac", help="label of the DiffRepSAC runs"),
    "--baseline-kwargs": dict(default="dict()", help="arguments over the baselines' entries"),
    "--baseline-suffix": dict(default="", help="appended to the baselines' labels (e.g. _loop2024)"),
}


def build_parser() -> argparse.ArgumentParser:
    """:return: The command-line parser of the benchmark (no abbreviations: ``--seed 1`` is not ``--seeds 1``)"""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter, allow_abbrev=False
    )
    for flag, options in _OPTIONS.items():
        parser.add_argument(flag, **options)
    return parser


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
        names = [args.diffrep_name if algo == "diffrep_sac" else algo + args.baseline_suffix for algo in algos]
        chosen = {
            name: Label(algo, overrides=profile.algo_overrides.get(algo, {})) for name, algo in zip(names, algos, strict=True)
        }
        if len(chosen) < len(algos):
            repeated = sorted({name for name in names if names.count(name) > 1})
            parser.error(
                f"--algos {' '.join(algos)} gives the label(s) {repeated} twice: name each algorithm once"
                + (f" (--diffrep-name {args.diffrep_name!r} is also a baseline's label)" if "diffrep_sac" in algos else "")
            )
    drop = tuple(args.diffrep_drop)
    for name, label in chosen.items():
        if label.algo == "diffrep_sac":
            chosen[name] = dataclasses.replace(
                label, drop_keys=tuple(dict.fromkeys(label.drop_keys + drop)), overrides={**label.overrides, **diffrep}
            )
        else:
            chosen[name] = dataclasses.replace(label, overrides={**label.overrides, **baseline})
    return chosen


def plan_runs(args: argparse.Namespace, profile: Profile, labels: dict[str, Label]) -> list[RunSpec]:
    """
    :return: The runs: every (env, label, seed) the profile runs (an env given with ``--envs`` that is not in the
        profile runs every label), with the profile's budget of (env, label) unless ``--steps`` is given; the settings
        of each (env, label) are prepared once (its envs made and closed)
    :raises SystemExit: If a label cannot be prepared on an env (naming both and why)
    """
    out = Path(args.out)
    checkpoints = Path(args.checkpoint_dir) if args.checkpoint_dir else out / "checkpoints"
    seeds = list(dict.fromkeys(args.seed)) if args.seed else list(range(profile.seeds if args.seeds is None else args.seeds))
    eval_freq = profile.eval_freq if args.eval_freq is None else args.eval_freq
    eval_episodes = profile.eval_episodes if args.eval_episodes is None else args.eval_episodes
    spec = partial(RunSpec, eval_freq=eval_freq, eval_episodes=eval_episodes, out=out, checkpoint_root=checkpoints)
    spec = partial(spec, checkpoint_freq=args.checkpoint_freq, device=args.device)
    specs = []
    for env_id in args.envs or list(profile.envs):
        for name, label in labels.items():
            budget = profile.budget(name, env_id) if env_id in profile.envs else _DEFAULT_STEPS
            if budget is None:  # the label does not run on this env of the profile
                continue
            budget = budget if args.steps is None else args.steps
            try:
                settings = run_settings(label, env_id, budget)
            except Exception as error:
                raise SystemExit(f"{name} on {env_id}: cannot be prepared ({type(error).__name__}: {error})") from error
            specs += [spec(name, label, env_id, seed, budget, settings=settings) for seed in seeds]
    return specs


def make_executor(args: argparse.Namespace, parser: argparse.ArgumentParser) -> Executor:
    """:return: The executor that ``--executor``, ``--scheduler``, ``--jobs`` and ``--threads`` choose"""
    if args.executor == "dask":
        return DaskExecutor(args.jobs, args.threads or 1, args.scheduler)
    if args.scheduler is not None:
        parser.error("--scheduler goes with --executor dask")
    return ProcessPoolExecutor(args.jobs, args.threads or 1) if args.jobs > 1 else InProcessExecutor()


def main(argv: list[str] | None = None) -> None:
    """
    ``python -m sb3_diffrep.benchmark [options]`` (see the module docstring).

    :param argv: Command line without the program name (default: ``sys.argv[1:]``)
    :raises SystemExit: On bad options; after the summary, if runs failed
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.threads > 0:
        th.set_num_threads(args.threads)
    profiles = PROFILES if args.profile_file is None else load_profiles(args.profile_file)
    if args.profile is not None and args.profile not in profiles:
        parser.error(f"--profile {args.profile!r} is not one of {list(profiles)} ({args.profile_file or 'shipped'})")
    profile = profiles[args.profile] if args.profile else AD_HOC_PROFILE
    if args.seed is not None and args.seeds is not None:
        parser.error("give --seed S [S ...] (these seeds) or --seeds K (0 .. K-1), not both")
    window = profile.window if args.window is None else args.window
    out, first = Path(args.out), list(profile.labels or profile.algos)
    if args.summarize:
        envs = [env for env in envs_on_record(out, [], list(profile.envs)) if not args.envs or env in args.envs]
        if not envs:
            parser.error(f"--summarize: no runs under {out / 'runs'}")
        summarize(out, envs, first, window, args.reference, profile.read_at, profile.headline)
        print(f"wrote {out / 'summary.md'}, overview.md and the curves of {len(envs)} env(s) from the runs on disk")
        return
    if not (args.envs or profile.envs):
        parser.error("give --envs or --profile")
    labels = select_labels(args, profile, parser)
    specs = plan_runs(args, profile, labels)
    problems = run_all(specs, make_executor(args, parser))
    # Every env with a finished run in the folder, the profile's in its order: a command on a subset keeps the rest
    # (an env whose runs all failed has nothing to summarise).
    envs = envs_on_record(out, [], list(profile.envs))
    if envs:
        labels_in_order = list(dict.fromkeys([*(profile.labels or {}), *labels]))
        print(summarize(out, envs, labels_in_order, window, args.reference, profile.read_at, profile.headline))
    if problems:
        raise SystemExit(f"{len(problems)} run(s) did not finish:\n" + "\n".join(problems))
