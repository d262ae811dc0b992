"""
The benchmark's report, from the runs on disk alone: ``summary.md`` (per env, one row per run folder: final return,
IQM with a bootstrap CI, AUC, env steps to SAC's final return after the warm-up, the paper's last-window mean, env
steps/s; where the labels' budgets differ or a profile names ``read_at`` steps, the return of every label at each of
those env steps; the return at equal wall-clock; success rates; settings and commits) and with a ``reference`` folder
the price of partial observability of the ``-MaskedVel-v5`` tasks. Every column is defined in the docs
(``docs/guide/benchmark.md``, "The summary"). :func:`summarize` also writes the overview's table and every figure
(:mod:`~sb3_diffrep.benchmark.report`, where rliable is installed), each label in its algorithm's colour and marker
(:func:`styles`).
"""

from __future__ import annotations

import warnings
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sb3_diffrep.benchmark.records import CSV_FIELDS, load_results, read_record, stopped_runs
from sb3_diffrep.benchmark.stats import (
    area_under_curve,
    interquartile_mean,
    interquartile_mean_ci,
    ratio_of_means_ci,
    steps_to_reach,
)
from sb3_diffrep.checkpoint.archive import write_atomically
from sb3_diffrep.envs import base_env_id

_TABLE_HEADER = [
    "| algorithm | seeds | env steps | final return | IQM [95% CI] | AUC | steps to SAC's final | last-window mean "
    "| env steps/s | × SAC |",
    "|---|---|---|---|---|---|---|---|---|---|",
]
WALL_CLOCK_NOTE = "wall-clock curves compare algorithms only if every run had a CPU core to itself"

#: Colour (Okabe and Ito's colour-blind-safe palette) and marker of each algorithm's labels, in every figure.
FAMILIES: dict[str, tuple[str, str]] = {
    "diffrep_sac": ("#D55E00", "o"),
    "sac": ("#0072B2", "s"),
    "diffrep_crossq": ("#CC79A7", "D"),
    "crossq": ("#009E73", "^"),
    "diffrep_td3": ("#E69F00", "P"),
    "td3": ("#56B4E9", "v"),
    "ppo_lstm": ("#000000", "X"),
    "tqc": ("#F0E442", "h"),
}
_DASHES: list[Any] = ["-", "--", ":", "-.", (0, (5, 1, 1, 1)), (0, (1, 3)), (0, (8, 2)), (0, (3, 1, 1, 1, 1, 1))]
_DASHES += [(0, (8, 2, 1, 2)), (0, (2, 1))]


def family(name: str) -> str:
    """:return: A run name's algorithm: the longest of :data:`FAMILIES` it is or begins (``<it>_``), else its label"""
    label = name.partition("@")[0]
    return max((key for key in FAMILIES if label == key or label.startswith(key + "_")), key=len, default=label)


def styles(names: Sequence[str]) -> dict[str, dict[str, Any]]:
    """
    :param names: Run names
    :return: Name → matplotlib keywords: its algorithm's colour and marker; a solid line and a filled marker for the
        algorithm's own label, the other line styles and open markers for its variants (in name order)
    """
    found = {}
    for name in names:
        variants = sorted(other for other in names if family(other) == family(name) and other != family(other))
        index = 1 + variants.index(name) if name in variants else 0
        colour, marker = FAMILIES.get(family(name), ("#777777", "*"))
        face = colour if index == 0 else "white"
        found[name] = dict(color=colour, marker=marker, linestyle=_DASHES[index % len(_DASHES)], markerfacecolor=face)
    return found


def finished_runs(
    out: Path, env_id: str, first: Sequence[str] = ()
) -> dict[str, tuple[list[np.ndarray], list[dict[str, Any]]]]:
    """
    :param out: Results folder
    :param env_id: Gymnasium id
    :param first: Labels to report first, in this order; the others follow in alphabetical order
    :return: Name → (the evaluations of each finished seed, in seed order; their ``seed<k>.json``), one entry per run
        folder: named by its label, or ``<label>@<digest8>`` where runs of the label with other settings are on record
    """
    table = load_results(out, [env_id])
    labels = dict(zip(table["folder"], table["label"], strict=True))
    counts = Counter(labels.values())

    def order(folder: str) -> tuple[int, str]:
        return (list(first).index(labels[folder]) if labels[folder] in first else len(first), folder)

    found = {}
    for folder in sorted(labels, key=order):
        rows = table[table["folder"] == folder]
        runs = [frame[CSV_FIELDS].to_records(index=False) for _, frame in rows.groupby("seed", sort=True)]
        paths = [out / "runs" / env_id / folder / f"seed{seed}.json" for seed in sorted(set(rows["seed"]))]
        found[labels[folder] if counts[labels[folder]] == 1 else folder] = (
            runs,
            [read_record(p) for p in paths if p.exists()],
        )
    return found


def label_runs(found: dict[str, tuple[list[np.ndarray], list[dict[str, Any]]]], label: str) -> tuple[str, list[np.ndarray]]:
    """
    :param found: :func:`finished_runs`
    :param label: A label
    :return: ``(name, runs)`` of the label's folder, or where it has several (``<label>@<digest8>``), of the one with the
        most seeds, then the most evaluations; ``("", [])`` if it has none
    """
    names = [name for name in found if name == label or name.startswith(label + "@")]
    best = max(names, key=lambda name: (len(found[name][0]), max(len(run) for run in found[name][0])), default="")
    return best, found[best][0] if best else []


def common_evaluations(runs: list[np.ndarray], field: str) -> tuple[np.ndarray, np.ndarray]:
    """:return: The evaluation steps all seeds have, and ``field`` on them (seeds × evaluations)"""
    length = min(len(run) for run in runs)
    return runs[0]["step"][:length], np.stack([run[field][:length] for run in runs])


def _success_table(runs_by_label: dict[str, list[np.ndarray]]) -> list[str]:
    """Success rate by evaluation step (mean ± std over seeds), for the labels whose env reports ``is_success``."""
    rows = {}
    for label, runs in runs_by_label.items():
        if "eval_success_rate" not in (runs[0].dtype.names or ()) or np.all(np.isnan(runs[0]["eval_success_rate"])):
            continue
        steps, rates = common_evaluations(runs, "eval_success_rate")
        rows[label] = (steps, rates.mean(axis=0), rates.std(axis=0))
    if not rows:
        return []
    steps = max((row[0] for row in rows.values()), key=len)
    lines = ["Success rate by env step (mean ± std over seeds):", ""]
    lines += ["| algorithm | " + " | ".join(str(int(step)) for step in steps) + " |", "|---|" + "---|" * len(steps)]
    for label, (_, mean, std) in rows.items():
        cells = [f"{m:.2f} ± {s:.2f}" for m, s in zip(mean, std, strict=True)] + ["–"] * (len(steps) - len(mean))
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return ["", *lines]


def _warmup(infos: list[dict[str, Any]]) -> int:
    """:return: The largest ``learning_starts`` of the runs (their ``seed<k>.json``), 0 if none records it"""
    return max((int(info["settings"].get("learning_starts", 0)) for info in infos), default=0)


def _iqm_text(values: np.ndarray, fewer: str = "–") -> str:
    """:return: ``IQM [low, high]`` of per-seed scores (:func:`interquartile_mean_ci`), ``fewer`` for under 3 seeds"""
    if len(values) < 3:
        return fewer
    iqm, low, high = interquartile_mean_ci(values)
    return f"{iqm:.1f} [{low:.1f}, {high:.1f}]"


def budget_of(runs: list[np.ndarray]) -> int:
    """:return: A label's budget: the env steps of the last evaluation that all its seeds have"""
    return min(int(run["step"][-1]) for run in runs)


def _budgets(runs_by_label: dict[str, list[np.ndarray]]) -> list[int]:
    """:return: The labels' budgets (:func:`budget_of`), sorted"""
    return sorted({budget_of(runs) for runs in runs_by_label.values()})


def returns_at(runs: list[np.ndarray], step: int) -> np.ndarray:
    """:return: Each seed's evaluation return at ``step`` (interpolated linearly between its evaluations)"""
    return np.array([np.interp(step, run["step"], run["eval_return_mean"]) for run in runs])


def window_mean(run: np.ndarray, step: int, window: int) -> float:
    """:return: The paper's statistic of one run at ``step``: the mean of its evaluations in ``(step - window, step]``"""
    inside = (run["step"] > step - window) & (run["step"] <= step)
    return float(run["eval_return_mean"][inside].mean())


def _budget_table(runs_by_label: dict[str, list[np.ndarray]], read_at: Sequence[int] = (), window: int = 0) -> list[str]:
    """
    The return of every label at each label's budget, where the budgets differ, and at the ``read_at`` env steps: the
    IQM over seeds, then (at the ``read_at`` steps) mean ± std and the last-window mean (see the module docstring).
    """
    steps = sorted({*_budgets(runs_by_label), *read_at})
    if len(steps) < 2:
        return []
    lines = ["", "Return at equal env steps (IQM [95% CI] over seeds; the mean of fewer; –: past the label's budget):", ""]
    lines += ["| algorithm | " + " | ".join(f"{step} steps" for step in steps) + " |", "|---|" + "---|" * len(steps)]
    for label, runs in runs_by_label.items():
        cells = []
        for step in steps:
            values = returns_at(runs, step) if step <= budget_of(runs) else None
            cells.append("–" if values is None else _iqm_text(values, f"{values.mean():.1f} (mean of {len(runs)})"))
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    if not read_at:
        return lines
    steps = sorted({*read_at, *(budget_of(runs) for runs in runs_by_label.values())})
    lines += ["", f"Return, mean ± std over seeds / the last-window mean (evaluations in the last {window} env steps):", ""]
    lines += ["| algorithm | " + " | ".join(f"{step} steps" for step in steps) + " |", "|---|" + "---|" * len(steps)]
    for label, runs in runs_by_label.items():
        cells = []
        for step in steps:
            if step > budget_of(runs):
                cells.append("–")
                continue
            values = returns_at(runs, step)
            windowed = np.array([window_mean(run, step, window) for run in runs])
            cells.append(f"{values.mean():.1f} ± {values.std():.1f} / {windowed.mean():.1f} ± {windowed.std():.1f}")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return lines


def _row(
    label: str, runs: list[np.ndarray], window: int, sac_final: float | None, speeds: dict[str, float], warmup: int = 0
) -> str:
    """One label's row of the env table (``warmup``: env steps of the untrained policy, see the module docstring)."""
    final = np.array([run["eval_return_mean"][-1] for run in runs])
    windowed = np.array([window_mean(run, run["step"][-1], window) for run in runs])
    auc = np.array([area_under_curve(run["step"], run["eval_return_mean"]) for run in runs])
    reach = "–"
    if sac_final is not None:
        steps, curves = common_evaluations(runs, "eval_return_mean")
        trained = steps > warmup
        reached = steps_to_reach(steps[trained], interquartile_mean(curves[:, trained]), sac_final)
        reach = "not reached" if reached is None else str(reached)
    budgets = "/".join(str(int(step)) for step in sorted({int(run["step"][-1]) for run in runs}))
    ratio = f"{speeds[label] / speeds['sac']:.2f}" if "sac" in speeds else "–"
    return (
        f"| {label} | {len(runs)} | {budgets} | {final.mean():.1f} ± {final.std():.1f} | {_iqm_text(final)} | "
        f"{auc.mean():.1f} ± {auc.std():.1f} | {reach} | {windowed.mean():.1f} ± {windowed.std():.1f} | "
        f"{speeds[label]:.1f} | {ratio} |"
    )


def _at_time(runs: list[np.ndarray], field: str, time: float) -> float:
    """:return: The mean over seeds of ``field`` interpolated linearly in wall-clock time at ``time``"""
    return float(np.mean([np.interp(time, run["wall_time_s"], run[field]) for run in runs]))


def _wallclock_table(runs_by_label: dict[str, list[np.ndarray]]) -> list[str]:
    """Return and env steps of every label at the wall-clock time each label finished (see the module docstring)."""
    if len(runs_by_label) < 2:
        return []
    ends = {label: float(np.mean([run["wall_time_s"][-1] for run in runs])) for label, runs in runs_by_label.items()}
    order = sorted(ends, key=ends.__getitem__)
    lines = ["", f"Return (env steps reached) at equal wall-clock, when each label finished ({WALL_CLOCK_NOTE}):", ""]
    lines += ["| algorithm | " + " | ".join(f"{ends[label]:.0f} s ({label})" for label in order) + " |"]
    lines += ["|---|" + "---|" * len(order)]
    for label, runs in runs_by_label.items():
        cells = [
            (
                f"{_at_time(runs, 'eval_return_mean', ends[end]):.1f} ({_at_time(runs, 'step', ends[end]):.0f})"
                if ends[end] <= ends[label]
                else "–"
            )
            for end in order
        ]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return lines


def _settings_section(infos_by_label: dict[str, list[dict[str, Any]]]) -> list[str]:
    """Each label's effective settings, the commits of its runs and the CPUs they ran on (from ``seed<k>.json``)."""
    lines = []
    for label, infos in infos_by_label.items():
        if not infos:
            continue
        commits = sorted(
            {f"{s['commit'] or 'unknown'}{' (dirty)' if s['dirty'] else ''}" for i in infos for s in i["sessions"]}
        )
        # the machines of the sessions that recorded one (older records did not): the same commit and seed repeat a run
        # bit for bit only on the same kind of CPU
        recorded = [s["machine"] for i in infos for s in i["sessions"] if s.get("machine")]
        cpus = sorted({f"{machine['cpu'] or 'unknown'} ({machine['cpu_capability']})" for machine in recorded})
        settings = ", ".join(f"{key}={value}" for key, value in infos[0]["settings"].items())
        machines = f"; CPUs: {', '.join(cpus)}" if cpus else ""
        lines.append(f"- **{label}**: `{infos[0]['algorithm']}`, {settings}; commits: {', '.join(commits)}{machines}")
    return ["", "Settings (seed 0's; every seed has the same) and commits:", "", *lines] if lines else []


def _env_section(out: Path, env_id: str, algos: list[str], window: int, read_at: Sequence[int] = ()) -> list[str]:
    """The markdown of one env."""
    found = finished_runs(out, env_id, algos)
    runs_by_label = {label: runs for label, (runs, _) in found.items()}
    speeds = {label: float(np.mean([run["env_steps_per_s"][-1] for run in runs])) for label, runs in runs_by_label.items()}
    sac_final, (sac_name, sac_runs) = None, label_runs(found, "sac")
    if sac_runs:
        sac_final = float(interquartile_mean(np.array([run["eval_return_mean"][-1] for run in sac_runs])))
        speeds["sac"] = speeds[sac_name]
    infos_by_label = {label: records for label, (_, records) in found.items()}
    lines = [f"## {env_id}", ""]
    if sac_name not in ("", "sac"):
        lines += [
            f"SAC's columns (steps to SAC's final, × SAC) compare with `{sac_name}`, the `sac` runs with most seeds.",
            "",
        ]
    lines += _TABLE_HEADER
    lines += [
        _row(label, runs, window, sac_final, speeds, _warmup(infos_by_label[label])) for label, runs in runs_by_label.items()
    ]
    stopped = stopped_runs(out, env_id)
    if stopped:
        lines += ["", "Stopped early by a callback (not finished: left out of every table and curve):", ""]
        lines += [
            f"- `{run['folder']}` seed {run['seed']}: env step {run['stopped_early_at']} of {run['steps']}" for run in stopped
        ]
    lines += _budget_table(runs_by_label, read_at, window)
    lines += _wallclock_table(runs_by_label)
    lines += _success_table(runs_by_label)
    lines += _settings_section(infos_by_label)
    return [*lines, ""]


def envs_on_record(out: Path, envs: Sequence[str], order: Sequence[str] = ()) -> list[str]:
    """
    :param out: Results folder
    :param envs: Gymnasium ids that must be reported (those of the runs just made)
    :param order: Gymnasium ids in the order to report them (a profile's); the others follow in alphabetical order
    :return: ``envs`` and every env with a finished run under ``<out>/runs/``, so that a command run on some envs
        rewrites ``summary.md`` with the other envs' sections kept
    """
    runs = out / "runs"
    found = {path.name for path in runs.iterdir() if any(path.glob("*/seed*.done"))} if runs.is_dir() else set()
    wanted = found | set(envs)
    return [env for env in dict.fromkeys([*order, *sorted(wanted)]) if env in wanted]


#: Recorded settings that belong to the task, not to the algorithm: the masked task's observation history
#: (``frame_stack``) and each env's own options (``env_kwargs``). The price compares runs equal in everything else.
TASK_SETTINGS = frozenset({"frame_stack", "env_kwargs"})


def _algorithm_settings(infos: list[dict[str, Any]]) -> dict[str, str] | None:
    """:return: Seed 0's algorithm class and settings (its ``seed<k>.json``) less :data:`TASK_SETTINGS`; None unrecorded"""
    if not infos or "settings" not in infos[0]:
        return None
    settings = {key: value for key, value in infos[0]["settings"].items() if key not in TASK_SETTINGS}
    return {"algorithm": infos[0].get("algorithm", ""), **settings}


def fully_observed_match(
    label: str, masked_infos: list[dict[str, Any]], observed: dict[str, tuple[list[np.ndarray], list[dict[str, Any]]]]
) -> tuple[str, list[np.ndarray], str]:
    """
    The fully observed runs a masked label's price is taken against.

    :param label: The masked runs' name (:func:`finished_runs`)
    :param masked_infos: Their ``seed<k>.json``
    :param observed: :func:`finished_runs` of the fully observed task
    :return: ``(name, runs, settings)``: the folder whose algorithm and settings are the masked runs' but for
        :data:`TASK_SETTINGS` (under any label, the same label's first), ``settings="same"``; else the same label's
        folder (:func:`label_runs`) with ``settings`` naming each setting that differs (``key: masked / fully observed``,
        ``–`` where one does not set it), or ``"not recorded"`` without both ``seed<k>.json``; ``("", [], "")`` if neither
    """
    base = label.partition("@")[0]
    wanted = _algorithm_settings(masked_infos)
    if wanted is not None:
        same = [name for name, (_, infos) in observed.items() if _algorithm_settings(infos) == wanted]
        if same:
            name = min(same, key=lambda name: name.partition("@")[0] != base)  # the first of the same label, if any
            return name, observed[name][0], "same"
    name, runs = label_runs(observed, base)
    if not name:
        return "", [], ""
    theirs = _algorithm_settings(observed[name][1])
    if wanted is None or theirs is None:
        return name, runs, "not recorded"
    differences = [
        f"{key}: {wanted.get(key, '–')} / {theirs.get(key, '–')}"
        for key in sorted(wanted.keys() | theirs.keys())
        if wanted.get(key) != theirs.get(key)
    ]
    return name, runs, "differ: " + ", ".join(differences)


def price_of_partial_observability(out: Path, reference: Path, envs: Sequence[str], algos: list[str]) -> list[str]:
    """
    :param out: Results folder with ``-MaskedVel-v5`` runs
    :param reference: Results folder with the fully observed tasks' runs (matched by :func:`fully_observed_match`)
    :param envs: Gymnasium ids (those without a fully observed task are skipped)
    :param algos: Run labels to report first (see :func:`summarize`)
    :return: The markdown section (see the module docstring); empty when no label has both
    """
    rows = []
    for env_id in envs:
        base = base_env_id(env_id)
        if base == env_id:
            continue
        observed_runs = finished_runs(reference, base)
        masked_found = finished_runs(out, env_id, algos)
        masked_runs = {label: runs for label, (runs, _) in masked_found.items()}
        budgets = _budgets(masked_runs)
        for label, (masked, infos) in masked_found.items():
            name, observed_all, settings = fully_observed_match(label, infos, observed_runs)
            # At its own budget and at every smaller budget of the env's labels (e.g. CrossQ's 20K for the 50K runs)
            for step in [budget for budget in budgets if budget <= budget_of(masked)]:
                full = [run for run in observed_all if run["step"][-1] >= step]
                observed = returns_at(full, step)
                if len(full) == 0 or observed.mean() <= 0:
                    continue
                finals = returns_at(masked, step)
                ratio, low, high = ratio_of_means_ci(finals, observed)
                interval = "–" if np.isnan(low) else f"[{low:.2f}, {high:.2f}]"
                rows.append(
                    f"| {env_id} | {label} | {name} ({settings}) | {len(masked)}/{len(full)} | {step} | "
                    f"{finals.mean():.1f} ± {finals.std():.1f} | {observed.mean():.1f} ± {observed.std():.1f} | "
                    f"{ratio:.2f} {interval} |"
                )
    if not rows:
        return []
    header = [
        "## The price of partial observability",
        "",
        f"Return on the masked task over the fully observed task's at the same env step, at the label's budget and at "
        f"the env's smaller budgets (fully observed runs: `{reference}`, those of the same algorithm and settings but "
        f"for {', '.join(f'`{key}`' for key in sorted(TASK_SETTINGS))}, else the same label's, whose differing settings "
        "are named: masked / fully observed); mean ± std over seeds, ratio of the means with a 95% bootstrap interval "
        "over both sets of seeds (1: no loss; no interval, –, with fewer than 2 seeds on a side or a fully observed seed "
        "<= 0, whose resamples can have a mean near or below 0).",
        "",
        "| task | algorithm | fully observed runs (settings) | seeds (masked/full) | env steps | masked | fully observed "
        "| ratio [95% CI] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    return [*header, *rows, ""]


def summarize(
    out: Path,
    envs: list[str],
    algos: list[str],
    window: int,
    reference: Path | None = None,
    read_at: Sequence[int] = (),
    headline: Sequence[str] = (),
) -> str:
    """
    Write ``summary.md`` (see the module docstring), then the overview and every figure
    (:func:`~sb3_diffrep.benchmark.report.write_overview`; a warning instead without rliable); return the markdown.

    :param out: Results folder
    :param envs: Gymnasium ids
    :param algos: Run labels to report first; other labels found under ``runs/<env>/`` follow
    :param window: Env steps of the final window of the paper's statistic
    :param reference: Results folder of the fully observed tasks, for the price of partial observability
    :param read_at: Env steps at which every label is also read (a profile's ``read_at``), besides the labels' budgets
    :param headline: Labels the overview shows beside the algorithms' own (a profile's ``headline``)
    :return: The markdown
    """
    lines = ["# Benchmark summary", ""]
    for env_id in envs:
        lines += _env_section(out, env_id, algos, window, read_at)
    if reference is not None:
        lines += price_of_partial_observability(out, reference, envs, algos)
    markdown = "\n".join(lines)
    write_atomically(out / "summary.md", lambda handle: handle.write(markdown.encode()))
    try:
        from sb3_diffrep.benchmark.report import write_overview

        write_overview(out, envs, algos, read_at, headline)
    except ImportError as error:
        warnings.warn(f"overview.md and its figures not written: {error}")
    return markdown
