"""The benchmark's report: a markdown summary and learning-curve plots from the run CSVs."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from sb3_diffrep.benchmark.recorder import load_runs
from sb3_diffrep.benchmark.stats import interquartile_mean_ci

_TABLE_HEADER = [
    "| algorithm | seeds | final return | IQM [95% CI] | last-window mean | env steps/s | × SAC |",
    "|---|---|---|---|---|---|---|",
]


def _labels_found(out: Path, env_id: str, algos: list[str]) -> list[str]:
    """:return: ``algos``, then the other labels found under ``runs/<env>/`` (e.g. from an earlier command)"""
    folder = out / "runs" / env_id
    if not folder.exists():
        return list(algos)
    return [*algos, *sorted(path.name for path in folder.iterdir() if path.is_dir() and path.name not in algos)]


def _plot_curves(axis: Any, runs: list[np.ndarray], label: str) -> None:
    """Mean ± std over seeds of the evaluation return, on the evaluation steps all seeds have."""
    length = min(len(run) for run in runs)
    steps = runs[0]["step"][:length]
    curves = np.stack([run["eval_return_mean"][:length] for run in runs])
    mean, std = curves.mean(axis=0), curves.std(axis=0)
    axis.plot(steps, mean, label=label)
    axis.fill_between(steps, mean - std, mean + std, alpha=0.2)


def _success_table(runs_by_label: dict[str, list[np.ndarray]]) -> list[str]:
    """Success rate by evaluation step (mean ± std over seeds), for the labels whose env reports ``is_success``."""
    rows = {}
    for label, runs in runs_by_label.items():
        if "eval_success_rate" not in runs[0].dtype.names or np.all(np.isnan(runs[0]["eval_success_rate"])):
            continue
        length = min(len(run) for run in runs)
        rates = np.stack([run["eval_success_rate"][:length] for run in runs])
        rows[label] = (runs[0]["step"][:length], rates.mean(axis=0), rates.std(axis=0))
    if not rows:
        return []
    steps = max((row[0] for row in rows.values()), key=len)
    lines = ["Success rate by env step (mean ± std over seeds):", ""]
    lines += ["| algorithm | " + " | ".join(str(int(step)) for step in steps) + " |", "|---|" + "---|" * len(steps)]
    for label, (_, mean, std) in rows.items():
        cells = [f"{m:.2f} ± {s:.2f}" for m, s in zip(mean, std, strict=True)] + ["–"] * (len(steps) - len(mean))
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return ["", *lines]


def _env_section(out: Path, env_id: str, algos: list[str], window: int, plt: Any) -> list[str]:
    """The markdown of one env (and its ``curves_<env>.png``)."""
    lines = [f"## {env_id}", "", *_TABLE_HEADER]
    speeds: dict[str, float] = {}
    figure, axis = plt.subplots(figsize=(6, 4))
    rows = []
    runs_by_label = {}
    for algo in _labels_found(out, env_id, algos):
        runs = load_runs(out, env_id, algo)
        if not runs:
            continue
        runs_by_label[algo] = runs
        final = np.array([run["eval_return_mean"][-1] for run in runs])
        windowed = np.array([run["eval_return_mean"][run["step"] > run["step"][-1] - window].mean() for run in runs])
        speeds[algo] = float(np.mean([run["env_steps_per_s"][-1] for run in runs]))
        iqm_text = "–"
        if len(runs) >= 3:
            iqm, low, high = interquartile_mean_ci(final)
            iqm_text = f"{iqm:.1f} [{low:.1f}, {high:.1f}]"
        rows.append((algo, len(runs), final, iqm_text, windowed))
        _plot_curves(axis, runs, algo)
    for algo, n_seeds, final, iqm_text, windowed in rows:
        ratio = f"{speeds[algo] / speeds['sac']:.2f}" if "sac" in speeds else "–"
        lines.append(
            f"| {algo} | {n_seeds} | {final.mean():.1f} ± {final.std():.1f} | {iqm_text} | "
            f"{windowed.mean():.1f} ± {windowed.std():.1f} | {speeds[algo]:.1f} | {ratio} |"
        )
    lines += _success_table(runs_by_label)
    axis.set(xlabel="env steps", ylabel="evaluation return", title=env_id)
    axis.legend()
    figure.savefig(out / f"curves_{env_id}.png", bbox_inches="tight", dpi=120)
    plt.close(figure)
    return [*lines, ""]


def summarize(out: Path, envs: list[str], algos: list[str], window: int) -> str:
    """
    Write ``summary.md`` and one ``curves_<env>.png`` per env; return the markdown.

    :param out: Results folder
    :param envs: Gymnasium ids
    :param algos: Run labels to report first; other labels found under ``runs/<env>/`` follow
    :param window: Env steps of the final window of the paper's statistic
    :return: The markdown
    """
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    lines = ["# Benchmark summary", ""]
    for env_id in envs:
        lines += _env_section(out, env_id, algos, window, plt)
    markdown = "\n".join(lines)
    (out / "summary.md").write_text(markdown)
    return markdown
