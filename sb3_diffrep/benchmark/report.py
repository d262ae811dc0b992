"""
The overview of a results folder, from the runs on disk alone (:func:`write_overview`, called by
:func:`~sb3_diffrep.benchmark.summary.summarize`): ``overview.png`` (the normalised score
of each algorithm's own label and each label of the profile's ``headline``, per task at equal env steps, point and 95%
interval, their IQM over tasks and seeds, env steps/s relative to SAC; ``overview_variants.png``: every label),
``curves.png`` (the tasks' learning curves of the same labels, budgets marked; ``curves_variants.png``: every label),
``curves_wallclock.png`` (against wall-clock time, where a task's budgets differ or a CrossQ label is there) and
``overview.md`` (a headline table, the figure's numbers, final returns, each seed's, env steps/s relative to SAC, and
the references). Statistics and
figures are rliable's (the ``[results]`` extra): its stratified bootstrap over seeds, IQM, probability of improvement,
interval plot and sample-efficiency curves. A label has its algorithm's colour and marker in every figure
(:func:`~sb3_diffrep.benchmark.summary.styles`).

The normalised score of a return ``R`` on a task is ``(R - Z) / (R_SAC - Z)``: ``R_SAC`` is the mean return of SAC's
runs (its folder of most seeds) at SAC's budget; ``Z`` is 0, or the untrained policy's return where that is lower
(rewards that are costs), the untrained policy's return being that of SAC's first evaluation. Every label is read at
the same env steps, SAC included: SAC's budget, each shorter budget of a label on the task and each ``read_at`` step
of the profile. A task without SAC's
runs, or where ``R_SAC - Z`` is under :data:`NEAR_ZERO` of the best label's ``R - Z``, has no score.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from sb3_diffrep.benchmark.summary import (
    WALL_CLOCK_NOTE,
    budget_of,
    common_evaluations,
    family,
    finished_runs,
    label_runs,
    returns_at,
    styles,
)
from sb3_diffrep.checkpoint.archive import write_atomically

#: A task has no score where SAC's margin over the zero point is under this fraction of the best label's.
NEAR_ZERO = 0.05
#: Bootstrap resamples of every interval.
REPS = 2000
#: Seeds below which an interval (a curve's band) is not drawn: the point alone.
MIN_SEEDS = 3
_RUNS = dict[str, dict[str, list[np.ndarray]]]  # task → run name → each seed's evaluations


def rliable() -> Any:
    """
    :return: rliable's ``library``, ``metrics`` and ``plot_utils``
    :raises ImportError: Naming the extra, if it is not installed or does not import (its arch 7.2 under pandas 3)
    """
    try:
        from rliable import library, metrics, plot_utils
    except (ImportError, TypeError) as error:
        raise ImportError(
            f"The results overview needs rliable and pandas<3: pip install 'sb3-diffrep[results]' ({error})"
        ) from error
    return library, metrics, plot_utils


def iqm(values: np.ndarray, axis: int | None = None) -> np.ndarray:
    """:return: rliable's IQM (``metrics.aggregate_iqm``: scipy's 25% trimmed mean), at the speed a bootstrap needs"""
    ordered = np.sort(values, axis=axis)
    size = ordered.size if axis is None else ordered.shape[axis]
    return np.take(ordered, np.arange(int(0.25 * size), size - int(0.25 * size)), axis=axis).mean(axis=axis)


def bootstrap(samples: list[np.ndarray], statistic: Callable[..., np.ndarray]) -> np.ndarray:
    """
    :param samples: One array per task (seeds first), each resampled over its own seeds (rliable's stratified bootstrap)
    :param statistic: Of the samples, an array
    :return: Its values, and the lower and upper ends of their 95% percentile intervals (3 rows)
    """
    state = np.random.get_state()
    np.random.seed(0)  # rliable draws from numpy's global generator: the same figures from the same runs
    try:
        points, intervals = rliable()[0].get_interval_estimates({"": samples}, statistic, reps=REPS)
    finally:
        np.random.set_state(state)
    return np.vstack([points[""], intervals[""]])


@dataclasses.dataclass
class Reference:
    """What a task's scores are normalised by (see the module docstring); ``note``: why it has none."""

    name: str = ""
    budget: int = 0
    sac_return: float = float("nan")
    untrained: float = float("nan")
    untrained_step: int = 0
    zero: float = float("nan")
    note: str = "no SAC runs"

    def score(self, returns: Any) -> Any:
        """:return: The normalised scores of ``returns``"""
        return (returns - self.zero) / (self.sac_return - self.zero)


def task_reference(runs: dict[str, list[np.ndarray]]) -> Reference:
    """:return: The reference of a task's runs (name → each seed's evaluations)"""
    name, sac = label_runs({name: (own, []) for name, own in runs.items()}, "sac")  # the folder of most seeds
    if not name:
        return Reference()
    budget = budget_of(sac)
    untrained = float(np.mean([run["eval_return_mean"][0] for run in sac]))
    ref = Reference(
        name, budget, float(returns_at(sac, budget).mean()), untrained, int(sac[0]["step"][0]), min(0.0, untrained), ""
    )
    best = max(float(returns_at(other, budget).mean()) for other in runs.values() if budget_of(other) >= budget)
    if ref.sac_return - ref.zero <= NEAR_ZERO * (best - ref.zero):
        ref.note = f"R_SAC − Z is under {NEAR_ZERO:.0%} of the best label's"
    return ref


@dataclasses.dataclass
class Group:
    """
    The labels compared at one set of env steps (``steps``: task → env steps; ``short``: ``@ 20k``); ``rows``: name →
    (3 × (tasks, all tasks, speed) estimates: :func:`bootstrap`, probability of improvement over SAC).
    """

    title: str
    short: str
    steps: dict[str, int]
    rows: dict[str, tuple[np.ndarray, float]] = dataclasses.field(default_factory=dict)

    def add(self, name: str, runs: _RUNS, refs: dict[str, Reference]) -> None:
        """Add the row of ``name``, where it has runs to the group's env steps on some task."""
        columns, scores, speeds, improvement, fewer = [], [], [], [], False
        for column, (env, step) in enumerate(self.steps.items()):
            own, ref = runs[env].get(name), refs[env]
            if own is None or budget_of(own) < step:
                continue
            columns.append(column)
            scores.append(ref.score(returns_at(own, step)))
            sac = ref.score(returns_at(runs[env][ref.name], step))
            improvement.append(rliable()[1].probability_of_improvement(scores[-1][:, None], sac[:, None]))
            if min(budget_of(own), ref.budget) == step:  # its speed where it is read at its own (or SAC's) budget
                sac_speed = np.mean([run["env_steps_per_s"][-1] for run in runs[env][ref.name]])
                speeds.append(np.array([run["env_steps_per_s"][-1] / sac_speed for run in own]))
            fewer |= len(own) < MIN_SEEDS
        if not columns:
            return
        full = len(columns) == len(self.steps)

        def statistic(*samples: np.ndarray) -> np.ndarray:
            tasks, pooled = samples[: len(columns)], samples[len(columns) :]
            whole = [iqm(np.concatenate(tasks)) if full else np.nan, iqm(np.concatenate(pooled)) if pooled else np.nan]
            return np.array([*(iqm(task) for task in tasks), *whole])

        estimates = np.full((3, len(self.steps) + 2), np.nan)
        estimates[:, [*columns, -2, -1]] = bootstrap([*scores, *speeds], statistic)
        estimates[1:, [column for column, task in zip(columns, scores, strict=True) if len(task) < MIN_SEEDS]] = np.nan
        estimates[1:, -2:] = np.nan if fewer else estimates[1:, -2:]
        self.rows[name] = estimates, float(np.mean(improvement)) if full else np.nan


def groups(runs: _RUNS, refs: dict[str, Reference], read_at: Sequence[int] = ()) -> list[Group]:
    """
    :return: The comparisons: at SAC's budget, then at each shorter budget of a label and each of the ``read_at`` env
        steps short of SAC's budget (tasks with a reference)
    """
    usable = {env: ref for env, ref in refs.items() if not ref.note}
    budgets = sorted({ref.budget for ref in usable.values()})
    if not usable:
        return []
    short = f"{budgets[0] / 1000:g}k" if len(budgets) == 1 else "SAC's budget"
    found = [
        Group(f"at SAC's budget ({' / '.join(map(str, budgets))} env steps)", short, {e: r.budget for e, r in usable.items()})
    ]
    shorter = {budget_of(own) for env, ref in usable.items() for own in runs[env].values() if budget_of(own) < ref.budget}
    shorter |= {step for step in read_at if step < max(budgets)}
    for step in sorted(shorter, reverse=True):
        found.append(
            Group(f"at {step} env steps", f"{step / 1000:g}k", {e: step for e, r in usable.items() if step < r.budget})
        )
    for group in found:
        for name in dict.fromkeys(name for env in runs for name in runs[env]):
            group.add(name, runs, refs)
    return [group for group in found if group.rows]


def _interval(estimates: np.ndarray, column: int) -> str:
    """:return: ``point [low, high]``, the point alone without an interval, ``–`` without either"""
    point, low, high = estimates[:, column]
    return "–" if np.isnan(point) else f"{point:.2f}" + ("" if np.isnan(low) else f" [{low:.2f}, {high:.2f}]")


def _short(value: float) -> str:
    """:return: ``value`` to 3 significant digits (at most 2 decimals, no exponent): 4886, 24.5, -7.48, 0.05"""
    return f"{value:.{min(2, max(0, 2 - int(np.floor(np.log10(max(abs(value), 1e-2))))))}f}"


def _table(title: str, columns: Sequence[str], rows: Mapping[str, Sequence[str]]) -> list[str]:
    """:return: A markdown table under ``title``, one row per algorithm"""
    lines = ["", title, "", "| algorithm | " + " | ".join(columns) + " |", "|---|" + "---|" * len(columns)]
    return lines + [f"| {name} | " + " | ".join(cells) + " |" for name, cells in rows.items()]


def _verdict(group: Group, name: str, refs: dict[str, Reference]) -> str:
    """
    :return: ``ahead / level / behind``: the number of the group's tasks where the label's 95% interval lies above
        SAC's at the same env steps, overlaps it, lies below it (``–`` where the label or SAC has no interval)
    """
    counts, estimates = [0, 0, 0], group.rows[name][0]
    for column, env in enumerate(group.steps):
        if refs[env].name not in group.rows:
            continue
        own, theirs = estimates[:, column], group.rows[refs[env].name][0][:, column]  # rows: (3, tasks + 2) each
        if np.isnan(own[1:]).any() or np.isnan(theirs[1:]).any():
            continue
        counts[0 if own[1] > theirs[2] else 2 if own[2] < theirs[1] else 1] += 1
    return " / ".join(map(str, counts)) if sum(counts) else "–"


def headline_table(found: list[Group], names: Sequence[str], refs: dict[str, Reference]) -> list[str]:
    """
    :return: One row per label of ``names`` (the algorithms' own and the headline labels, SAC's left out) and
        comparison: the overview in brief
    """
    lines = [
        "| algorithm | env steps | tasks | all tasks: IQM [95% CI] | P(> SAC) | tasks ahead / level / behind SAC "
        "| env steps/s ÷ SAC's |",
        "|---|---|---|---|---|---|---|",
    ]
    sac = {ref.name for ref in refs.values()}
    for group in found:
        for name in [name for name in names if name in group.rows and name not in sac]:
            estimates, improvement = group.rows[name]
            tasks = int(np.sum(~np.isnan(estimates[0, : len(group.steps)])))
            lines.append(
                f"| {name} | {group.short} | {tasks} of {len(group.steps)} | {_interval(estimates, -2)} | "
                + ("–" if np.isnan(improvement) else f"{improvement:.2f}")
                + f" | {_verdict(group, name, refs)} | {_interval(estimates, -1)} |"
            )
    return lines


def overview_markdown(
    runs: _RUNS, refs: dict[str, Reference], found: list[Group], figures: Sequence[str], names: Sequence[str]
) -> str:
    """
    :return: ``overview.md`` (see the module docstring), naming the ``figures`` written beside it; its parts between
        ``<!-- headline -->`` / ``<!-- definitions -->`` and their closing comments are for pages to include alone
        (the headline: :func:`headline_table` of the algorithms' own labels and the headline labels, ``names``)
    """
    lines = [
        "<!-- Written by python -m sb3_diffrep.benchmark --summarize from the runs under runs/: do not edit. -->",
        "",
        f"Figures: {', '.join(f'`{name}`' for name in figures)}.",
        "",
        "<!-- headline -->",
        *(headline_table(found, names, refs) if found else ["No task has SAC's runs: no normalised score."]),
        "<!-- /headline -->",
        "",
        "<!-- definitions -->",
        "- **Normalised score**: (R − Z) / (R_SAC − Z) of a run's evaluation return R at the stated env steps. 1 is R_SAC, "
        "the mean return of SAC's runs at SAC's budget on the task; 0 is Z: no return (0) or, where lower, the untrained "
        "policy's return (SAC's first evaluation), for tasks whose rewards are costs. Each task's R_SAC and Z: the "
        "references table.",
        "- **At equal env steps**: every label is read at the same env steps, SAC included: at SAC's budget, and in a "
        "table of its own at each shorter budget of a label (and each env step a profile reads at). A task has no score "
        f"without SAC's runs, or where R_SAC − Z is under {NEAR_ZERO:.0%} of the best label's.",
        f"- **IQM [95% CI]** over seeds, by rliable's stratified bootstrap ({REPS} resamples; the point alone under "
        f"{MIN_SEEDS} seeds); **all tasks**: the IQM of the scores of every task and seed, for the labels with runs on "
        "each; **P(> SAC)**: rliable's probability of improvement over SAC at the same env steps, averaged over the "
        "tasks; **ahead / level / behind**: the tasks where the label's interval lies above SAC's, overlaps it, lies "
        "below it.",
        "- Final returns: each label's at its own budget. Env steps/s: relative to SAC's on the task, as the runs measured "
        "them (training time only; comparable where every run had a CPU core to itself).",
        "<!-- /definitions -->",
        "",
        "| task | SAC's runs | SAC's budget | R_SAC | untrained policy (env step) | Z | untrained policy's score |",
        "|---|---|---|---|---|---|---|",
    ]
    for env, ref in refs.items():
        cells = f"{ref.budget} | {ref.sac_return:.1f} | {ref.untrained:.1f} ({ref.untrained_step}) | {ref.zero:.1f} | "
        cells = f"– | – | – | – | none: {ref.note}" if ref.note else cells + f"{ref.score(ref.untrained):.2f}"
        lines.append(f"| {env} | {ref.name or '–'} | {cells} |")
    for group in found:
        rows = {
            name: [*(_interval(estimates, column) for column in range(len(group.steps) + 1))]
            for name, (estimates, _) in group.rows.items()
        }
        for name, (_, improvement) in group.rows.items():
            rows[name].append("–" if np.isnan(improvement) else f"{improvement:.2f}")
        lines += _table(f"Normalised score {group.title}:", [*group.steps, "all tasks", "P(> SAC)"], rows)

    def final(own: list[np.ndarray]) -> str:
        returns = np.array([run["eval_return_mean"][-1] for run in own])
        return f"{returns.mean():.1f} ± {returns.std():.1f} ({budget_of(own)})"

    def speed(own: list[np.ndarray]) -> float:
        return float(np.mean([run["env_steps_per_s"][-1] for run in own]))

    finals, seeds, speeds = {}, {}, {}
    for name in dict.fromkeys(name for env in runs for name in runs[env]):
        pairs = [(runs[env].get(name), runs[env].get(refs[env].name)) for env in runs]
        finals[name] = [final(own) if own else "–" for own, _ in pairs]
        seeds[name] = [", ".join(_short(run["eval_return_mean"][-1]) for run in own) if own else "–" for own, _ in pairs]
        speeds[name] = [f"{speed(own) / speed(sac):.2f}" if own and sac else "–" for own, sac in pairs]
    lines += _table("Final return (mean ± std over seeds) at each label's budget (env steps):", list(runs), finals)
    lines += _table("Final return of each seed (seeds 0, 1, 2, ... in order):", list(runs), seeds)
    lines += _table("Env steps/s relative to SAC's (means over seeds):", list(runs), speeds)
    return "\n".join([*lines, ""])


def overview_figure(found: list[Group], style: dict[str, dict[str, Any]], names: Sequence[str]) -> Any:
    """
    :return: The interval plot of the groups' rows of ``names`` (rliable's ``plot_interval_estimates``), reference lines
        at 0 and 1
    """
    tasks = list(found[0].steps)
    keep = [*range(len(tasks)), *([len(tasks)] if len(tasks) > 1 else []), len(tasks) + 1]  # all tasks: if several
    metric_names = [[*tasks, "IQM, all tasks", "env steps/s ÷ SAC's"][column] for column in keep]
    points, intervals, colours, rows = {}, {}, {}, list[tuple[str, str]]()
    found = [group for group in found if set(group.rows) & set(names)]
    for group in found:
        for name, (estimates, _) in [(name, row) for name, row in group.rows.items() if name in names]:
            key = name if len(found) == 1 else f"{name} @ {group.short}"
            every = np.full((3, len(tasks) + 2), np.nan)
            every[:, [*(tasks.index(env) for env in group.steps), -2, -1]] = estimates
            points[key], intervals[key], colours[key] = every[0, keep], every[1:, keep], style[name]["color"]
            rows.insert(0, (key, name))  # rliable draws its first row at the bottom
    height = max(0.32 * len(rows), 1.6)
    xlabel = "normalised score: 1 is SAC's mean return at its budget, 0 no return (or the untrained policy's, if lower)"
    figure, axes = rliable()[2].plot_interval_estimates(
        points, intervals, metric_names, algorithms=[key for key, _ in rows], colors=colours, subfigure_width=2.1, max_ticks=3,
        row_height=height / len(rows), xlabel=xlabel + ("" if len(found) == 1 else "; each row at its env steps (@)"),
        xlabel_y_coordinate=0.11 - 0.6 / height,
    )  # fmt: skip
    for column, axis in enumerate(np.atleast_1d(axes)):
        title = metric_names[column]
        axis.set_title(title.replace("-", "-\n", 1) if len(title) > 16 else title, fontsize="x-large")
        axis.tick_params(labelsize="x-large")
        axis.set_ylim(-0.6, len(rows) - 0.4)  # every panel's rows level with the names, also where some are empty
        for end in np.cumsum([len(set(group.rows) & set(names)) for group in found])[:-1]:
            axis.axhline(len(rows) - end - 0.5, color="0.7", linewidth=0.8)
        for value, line in ((1.0, "--"), (0.0, ":")) if column < len(keep) - 1 else ((1.0, "--"),):
            axis.axvline(value, color="0.4", linestyle=line, linewidth=1, zorder=0)
        for y, (key, name) in enumerate(rows):
            axis.plot(points[key][column], y, marker=style[name]["marker"], color=style[name]["color"], mec="k", ms=7)
        shown = [0.0, 1.0, *(value for key, _ in rows for value in (points[key][column], *intervals[key][:, column]))]
        low, high = np.nanmin(shown), np.nanmax(shown)  # 0 and 1 in every panel
        axis.set_xlim(low - 0.08 * (high - low), high + 0.08 * (high - low))
    return figure


def bands(runs: _RUNS) -> dict[tuple[str, str], np.ndarray]:
    """:return: (task, name) → the IQM over seeds of its returns at each evaluation, with its 95% band (:func:`bootstrap`)"""
    found = {}
    for env, named in runs.items():
        for name, own in named.items():
            returns = common_evaluations(own, "eval_return_mean")[1]
            found[env, name] = bootstrap([returns], partial(iqm, axis=0))
            found[env, name][1:] = np.nan if len(returns) < MIN_SEEDS else found[env, name][1:]
    return found


def curves_figure(
    runs: _RUNS, names: list[str], field: str, ends: dict[str, int], band: dict[tuple[str, str], np.ndarray]
) -> Any:
    """
    :param runs: The tasks' runs
    :param names: The names drawn
    :param field: The x axis: ``step`` or ``wall_time_s``
    :param ends: Task → env steps where its axis ends (SAC's budget, where a label runs longer: named in the title)
    :param band: :func:`bands`
    :return: A grid of the tasks' curves (rliable's ``plot_sample_efficiency_curve``): IQM over seeds and 95% band
    """
    import matplotlib.pyplot as plt
    from matplotlib.ticker import EngFormatter

    runs = {env: found for env, found in runs.items() if set(names) & set(found)}  # the tasks with a curve drawn
    style, columns, rows = styles(names), min(len(runs), 2), -(-len(runs) // 2)
    figure, axes = plt.subplots(rows, columns, figsize=(5.2 * columns, 3.6 * rows), squeeze=False)
    for axis, (env, found) in zip(axes.ravel(), runs.items(), strict=False):
        for name in [name for name in names if name in found]:
            estimates = band[env, name]
            rliable()[2].plot_sample_efficiency_curve(
                common_evaluations(found[name], field)[1].mean(axis=0), {name: estimates[0]}, {name: estimates[1:]},
                algorithms=[name], colors={name: style[name]["color"]}, ax=axis, labelsize="medium", ticklabelsize="small",
                xlabel="env steps" if field == "step" else "wall-clock time (s)", ylabel="evaluation return",
                marker=style[name]["marker"], linewidth=1.5,
            )  # fmt: skip
            axis.lines[-1].set(
                linestyle=style[name]["linestyle"], markerfacecolor=style[name]["markerfacecolor"], markersize=4
            )
        longer = [name for name in names if name in found and budget_of(found[name]) > ends.get(env, np.inf)]
        cut = ", ".join(
            f"{name} to {budget_of(found[name]) / 1000:g}k: {returns_at(found[name], budget_of(found[name])).mean():.0f}"
            for name in longer
        )
        if field == "step":  # budgets marked
            for budget in {budget_of(own) for own in found.values()}:
                axis.axvline(budget, color="0.6", linestyle=":", linewidth=1, zorder=0)
            axis.set_xlim(0, 1.02 * (ends[env] if longer else max(budget_of(own) for own in found.values())))
            axis.xaxis.set_major_formatter(EngFormatter(sep=""))
        axis.set_title(env + (f"\n(cut at SAC's budget: {cut})" if cut and field == "step" else ""), fontsize="medium")
    for axis in axes.ravel()[len(runs) :]:
        axis.set_visible(False)
    handles = [plt.Line2D([], [], markersize=6, **style[name]) for name in names]
    handles += [plt.Line2D([], [], color="0.6", linestyle=":")] if field == "step" else []
    labels = [*names, "a label's budget"] if field == "step" else names
    figure.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, 0), ncol=min(len(handles), 3), frameon=False)
    title = "evaluation return: IQM over seeds (the mean of 3 or fewer) and 95% bootstrap band (rliable)"
    figure.suptitle(title if field == "step" else f"{title}\n{WALL_CLOCK_NOTE}", fontsize="medium")
    figure.tight_layout()
    return figure


def write_overview(
    out: Path, envs: Sequence[str], first: Sequence[str] = (), read_at: Sequence[int] = (), headline: Sequence[str] = ()
) -> str:
    """
    Write ``overview.md`` and the figures of a results folder (see the module docstring).

    :param out: Results folder
    :param envs: Gymnasium ids, in the order of the figures and tables
    :param first: Labels to report first (:func:`~sb3_diffrep.benchmark.summary.finished_runs`)
    :param read_at: Env steps at which every label is also compared (:func:`groups`)
    :param headline: Labels shown beside the algorithms' own labels in the headline table, ``overview.png`` and
        ``curves.png`` (a profile's ``headline``: e.g. a label with overrides that is the campaign's subject)
    :return: The markdown
    :raises ImportError: Without rliable (the ``[results]`` extra)
    """
    import matplotlib.pyplot as plt

    rliable()
    runs = {env: {name: found for name, (found, _) in finished_runs(out, env, first).items()} for env in envs}
    runs = {env: found for env, found in runs.items() if found}
    refs = {env: task_reference(found) for env, found in runs.items()}
    found, names = groups(runs, refs, read_at), list(dict.fromkeys(name for env in runs for name in runs[env]))
    own = [name for name in names if name == family(name) or name in headline] or names
    ends = {env: ref.budget for env, ref in refs.items() if not ref.note}
    draw = partial(curves_figure, runs, ends=ends, band=bands(runs))
    wallclock = any(len({budget_of(r) for r in found.values()}) > 1 for found in runs.values())
    wallclock |= any(family(name).endswith("crossq") for name in names)
    figures = {
        "overview.png": partial(overview_figure, found, styles(names), own) if found else None,
        "overview_variants.png": partial(overview_figure, found, styles(names), names) if found and own != names else None,
        "curves.png": partial(draw, own, "step"),
        "curves_variants.png": partial(draw, names, "step") if own != names else None,
        "curves_wallclock.png": partial(draw, own, "wall_time_s") if wallclock else None,
    }
    written: dict[str, Callable[[], Any]] = {file: make for file, make in figures.items() if make is not None}
    for file, make in written.items():  # written whole or not at all: two commands on one folder never leave a torn file
        figure = make()
        write_atomically(out / file, partial(figure.savefig, format="png", bbox_inches="tight", dpi=110))
        plt.close(figure)
    for file in figures.keys() - written.keys():  # a figure the runs no longer call for is not left beside the new ones
        (out / file).unlink(missing_ok=True)
    markdown = overview_markdown(runs, refs, found, list(written), own)
    write_atomically(out / "overview.md", lambda handle: handle.write(markdown.encode()))
    return markdown
