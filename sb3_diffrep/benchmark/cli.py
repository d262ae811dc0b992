"""
Side-by-side benchmark of the Diff-SR algorithms against SB3 SAC, TD3, TQC and CrossQ (and RecurrentPPO on POMDPs).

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
    python -m sb3_diffrep.benchmark --profile standard --labels diffrep_sac sac --envs Hopper-v5 --out bench

Outputs under ``--out``: ``runs/<env>/<algo>/seed<k>.csv`` (step, eval return mean/std, wall time, env steps/s,
peak memory, success rate), ``curves_<env>.png`` (mean ± std over seeds, against env steps),
``curves_<env>_wallclock.png`` (against wall-clock time) and ``summary.md`` (see :mod:`~sb3_diffrep.benchmark.summary`;
every env and label with runs in the folder, so a command on a subset keeps the others' sections).
Each run also writes ``seed<k>.json`` (the commit it ran on, versions, effective settings). Runs that finished are
skipped when the command is run again; a run that was interrupted (even by ``kill -9``) continues from its last
checkpoint (every ``--checkpoint-freq`` env steps, in ``--checkpoint-dir``) and writes the same evaluations as an
uninterrupted run. ``--jobs N`` runs N runs at a time in worker processes (one torch thread each by default);
``--executor dask`` runs them on dask.distributed instead (:mod:`~sb3_diffrep.benchmark.executors`): a
``LocalCluster`` of N workers on 127.0.0.1, or with ``--scheduler ADDRESS`` any running cluster (a run lost with its
worker is rescheduled and resumes from its checkpoint: put ``--checkpoint-dir`` on a path every worker sees).
``--device cuda`` builds every model on the GPU (not a setting of the run: a run may resume on another device).
For short budgets the warm-up (``learning_starts``) of every algorithm is capped at a quarter of the run.

    python -m sb3_diffrep.benchmark --profile standard --jobs 2 --out docs/results/standard   # MuJoCo suite, CrossQ
    python -m sb3_diffrep.benchmark --profile pomdp --seed 1 --out bench_pomdp   # only seed 1 (split a campaign)
    python -m sb3_diffrep.benchmark --profile standard --executor dask --scheduler tcp://10.0.0.5:8786 \
        --checkpoint-dir /shared/checkpoints --device cuda --out /shared/bench   # on a running dask cluster
    python -m sb3_diffrep.benchmark --profile pomdp --summarize --out bench_pomdp --reference docs/results/standard

``--seed S [S ...]`` runs exactly those seeds (``--seeds K``: ``0 .. K-1``), so that machines can share a campaign and
their folders be merged; ``--summarize`` writes ``summary.md`` and the curves from the runs on disk and runs nothing
(each file is written whole, to a temporary file renamed over it). Options are never abbreviated.

When a label's meaning changes, ``--relabel FROM TO --envs ... --why ...`` moves its runs to a label of their own
(:mod:`~sb3_diffrep.benchmark.relabel`); a command refuses runs on record made with other settings than their label's.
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
from sb3_diffrep.benchmark.relabel import RelabelError, relabel_runs
from sb3_diffrep.benchmark.runner import RecordedSettingsError, RunLockedError
from sb3_diffrep.benchmark.executors import EXECUTORS, DaskExecutor, Executor, InProcessExecutor, ProcessPoolExecutor
from sb3_diffrep.benchmark.scheduler import RunTask, run_tasks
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
    """The arguments of the modes other than running a campaign: throughput, relabelling, summaries, comparisons."""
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
    parser.add_argument(
        "--relabel",
        nargs=2,
        metavar=("FROM", "TO"),
        help="move the runs of label FROM on --envs to label TO (results and checkpoints; each seed<k>.json records "
        "the move and --why), then rewrite the summary; nothing runs",
    )
    parser.add_argument("--why", default="", help="with --relabel: why the runs move (recorded in each seed<k>.json)")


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


def plan_tasks(args: argparse.Namespace, profile: Profile, labels: dict[str, Label]) -> list[RunTask]:
    """
    :return: The runs: every (env, label, seed) the profile runs (an env given with ``--envs`` that is not in the
        profile runs every label), with the profile's budget of (env, label) unless ``--steps`` is given
    """
    out, checkpoints = Path(args.out), checkpoint_root(args)
    tasks = []
    for env_id in args.envs or list(profile.envs):
        for name, label in labels.items():
            budget = profile.budget(name, env_id) if env_id in profile.envs else _DEFAULT_STEPS
            if budget is None:
                continue
            for seed in seeds(args, profile):
                tasks.append(
                    RunTask(
                        name,
                        label,
                        env_id,
                        seed,
                        args.steps or budget,
                        args.eval_freq or profile.eval_freq,
                        args.eval_episodes or profile.eval_episodes,
                        out,
                        checkpoints,
                        args.checkpoint_freq,
                        device=args.device,
                    )
                )
    return tasks


def seeds(args: argparse.Namespace, profile: Profile) -> list[int]:
    """:return: the seeds of ``--seed``, else ``0 .. K-1`` with K from ``--seeds`` or the profile"""
    if args.seed:
        return list(dict.fromkeys(args.seed))
    return list(range(args.seeds if args.seeds is not None else profile.seeds))


def relabel(args: argparse.Namespace, profile: Profile, parser: argparse.ArgumentParser) -> None:
    """
    ``--relabel FROM TO`` (with ``--envs`` and ``--why``): move the runs of every env
    (:func:`~sb3_diffrep.benchmark.relabel.relabel_runs`: all or none), then rewrite ``summary.md`` with every env on
    record.

    :raises SystemExit: If ``--envs`` is missing, an option that selects runs is given (the whole label moves), or the
        runs cannot be moved (naming why; nothing has moved)
    """
    if not args.envs:
        parser.error("--relabel moves the runs of --envs: give them")
    selecting = [name for name in ("algos", "labels", "seeds", "steps") if getattr(args, name) is not None]
    if selecting:
        parser.error(f"--relabel moves every run of the label on --envs: --{', --'.join(selecting)} do not apply")
    out = Path(args.out)
    try:
        source, target = args.relabel
        moved = relabel_runs(out, args.envs, source, target, args.why, checkpoint_root(args))
    except (RelabelError, RunLockedError) as error:
        raise SystemExit(str(error)) from None
    print("\n".join(moved))
    summarize(
        out, envs_on_record(out, [], list(profile.envs)), list(profile.labels or profile.algos), args.window or profile.window
    )
    print(f"rewrote {out / 'summary.md'}")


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
    if args.relabel:
        relabel(args, profile, parser)
        return
    if args.why:
        parser.error("--why goes with --relabel")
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
    tasks = plan_tasks(args, profile, labels)
    try:
        problems = run_tasks(tasks, make_executor(args, parser))
    except RecordedSettingsError as error:
        raise SystemExit(str(error)) from None
    # Every env and label on record in the folder, the profile's in its order: a command on a subset keeps the rest.
    envs = envs_on_record(Path(args.out), [task.env_id for task in tasks], list(profile.envs))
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
