"""The overview of a results folder (sb3_diffrep.benchmark.report): figures and tables of synthetic runs, against the CSVs."""

import itertools
import sys

import numpy as np
import pytest

pytest.importorskip("rliable", exc_type=ImportError)  # the [results] extra

from matplotlib import image
from rliable import library, metrics

from sb3_diffrep.benchmark import report
from sb3_diffrep.benchmark.records import CSV_FIELDS
from sb3_diffrep.benchmark.stats import interquartile_mean, interquartile_mean_ci
from sb3_diffrep.benchmark.summary import FAMILIES, family, styles, summarize

SAC_HOPPER = [300.0, 330.0, 360.0]  # R_SAC = 330; the untrained policy's 50 > 0: Z = 0
DIFFREP_HOPPER = [400.0, 450.0, 500.0]
CROSSQ_HOPPER = [500.0, 600.0, 700.0]  # at 2000 env steps, its budget; SAC's there: 200, 220, 240
SAC_PENDULUM, DIFFREP_PENDULUM = [-200.0, -250.0, -300.0], [-150.0, -200.0, -250.0]  # costs: Z = the untrained -1000


def pooled_iqm(values):
    """The IQM of every task's and seed's score, as stats.interquartile_mean computes it."""
    return interquartile_mean(values, axis=None)


def write_run(out, env_id, folder, seed, steps, returns, speed):
    """A finished run's CSV (every column, wall-clock time from the speed) and its ``.done`` marker."""
    folder = out / "runs" / env_id / folder
    folder.mkdir(parents=True, exist_ok=True)
    rows = [",".join(CSV_FIELDS)] + [f"{s},{r},0,{s / speed},{speed},1,nan" for s, r in zip(steps, returns, strict=True)]
    (folder / f"seed{seed}.csv").write_text("\n".join(rows) + "\n")
    (folder / f"seed{seed}.done").touch()


@pytest.fixture
def results(tmp_path):
    for seed in range(3):
        hopper = tmp_path, "Hopper-v5"
        write_run(*hopper, "sac@00000001", seed, [1000, 2000, 3000], [50.0, 220.0 + 20 * (seed - 1), SAC_HOPPER[seed]], 100)
        write_run(*hopper, "diffrep_sac@00000002", seed, [1000, 2000, 3000], [50.0, 100.0, DIFFREP_HOPPER[seed]], 40)
        write_run(*hopper, "diffrep_sac_frozen@00000003", seed, [1000, 2000, 3000], [50.0, 60.0, 70.0 + seed], 60)
        write_run(*hopper, "crossq@00000004", seed, [1000, 2000], [40.0, CROSSQ_HOPPER[seed]], 10)
        write_run(tmp_path, "Pendulum-v1", "sac@00000005", seed, [1000, 2000], [-1000.0, SAC_PENDULUM[seed]], 100)
        write_run(tmp_path, "Pendulum-v1", "diffrep_sac@00000006", seed, [1000, 2000], [-900.0, DIFFREP_PENDULUM[seed]], 50)
        write_run(tmp_path, "InvertedPendulum-v5", "diffrep_sac@00000007", seed, [1000, 2000], [10.0, 900.0 + seed], 50)
    return tmp_path


def table(markdown, title):
    """The rows (algorithm → cells) of the markdown table that begins with ``title`` or under the line that does."""
    lines = markdown.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(title)) + (2 if title.startswith("|") else 4)
    body = itertools.takewhile(lambda line: line.startswith("| "), lines[start:])  # past the header and its rule
    return {cells[0]: cells[1:] for cells in (line.strip("| ").split(" | ") for line in body)}


def test_overview_figures_and_tables_from_the_runs(results):
    envs = ["Hopper-v5", "Pendulum-v1", "InvertedPendulum-v5"]
    markdown = report.write_overview(results, envs, ["diffrep_sac", "sac", "crossq"])
    assert (results / "overview.md").read_text() == markdown
    for name in ("overview.png", "overview_variants.png", "curves.png", "curves_variants.png", "curves_wallclock.png"):
        assert (results / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f"`{name}`" in markdown
        height, width, _ = image.imread(results / name).shape
        assert height > 200 and width > 200
    # The references: R_SAC, the untrained policy (SAC's first evaluation), Z and the untrained policy's score.
    references = table(markdown, "| task |")
    assert references == {
        "Hopper-v5": ["sac", "3000", "330.0", "50.0 (1000)", "0.0", f"{50 / 330:.2f}"],
        "Pendulum-v1": ["sac", "2000", "-250.0", "-1000.0 (1000)", "-1000.0", "0.00"],
        "InvertedPendulum-v5": ["–", "–", "–", "–", "–", "none: no SAC runs"],
    }
    # At SAC's budget: IQM (the mean, 3 seeds) of (R - Z) / (R_SAC - Z) per task, then over every task and seed.
    scores = table(markdown, "Normalised score at SAC's budget (2000 / 3000 env steps):")
    hopper, pendulum = np.array(DIFFREP_HOPPER) / 330, (np.array(DIFFREP_PENDULUM) + 1000) / 750
    row = scores["diffrep_sac"]
    pooled = np.concatenate([hopper, pendulum])
    assert [cell.split(" [")[0] for cell in row[:3]] == [
        f"{value:.2f}" for value in (hopper.mean(), pendulum.mean(), pooled_iqm(pooled))
    ]
    for cell, sample in zip(row, [hopper, pendulum, pooled], strict=False):
        low, high = map(float, cell.split(" [")[1].rstrip("]").split(", "))
        assert sample.min() - 0.005 <= low <= high <= sample.max() + 0.005  # within the sample (printed to 2 decimals)
    sac = np.array(SAC_HOPPER) / 330, (np.array(SAC_PENDULUM) + 1000) / 750
    improvement = [
        metrics.probability_of_improvement(ours[:, None], theirs[:, None])
        for ours, theirs in zip([hopper, pendulum], sac, strict=True)
    ]
    assert row[3] == f"{np.mean(improvement):.2f}"
    assert scores["sac"][:2] == ["1.00 [0.91, 1.09]", "1.00 [0.93, 1.07]"] and scores["sac"][3] == "0.50"
    assert scores["diffrep_sac_frozen"][1:] == ["–", "–", "–"]  # no Pendulum runs: no score over all tasks
    # At CrossQ's shorter budget, on Hopper only (Pendulum's SAC budget is that budget): every label read at 2000 steps.
    shorter = table(markdown, "Normalised score at 2000 env steps:")
    assert shorter["crossq"][0].startswith(f"{np.mean(CROSSQ_HOPPER) / 330:.2f} [")
    assert shorter["sac"][0].startswith(f"{220 / 330:.2f} [") and shorter["diffrep_sac"][0].startswith("0.30")
    finals = table(markdown, "Final return")
    assert finals["crossq"] == [f"600.0 ± {np.std(CROSSQ_HOPPER):.1f} (2000)", "–", "–"]
    assert finals["diffrep_sac"] == ["450.0 ± 40.8 (3000)", "-200.0 ± 40.8 (2000)", "901.0 ± 0.8 (2000)"]
    speeds = table(markdown, "Env steps/s relative to SAC's")
    assert speeds["diffrep_sac"] == ["0.40", "0.50", "–"] and speeds["crossq"] == ["0.10", "–", "–"]
    seeds = table(markdown, "Final return of each seed")
    assert seeds["diffrep_sac"] == ["400, 450, 500", "-150, -200, -250", "900, 901, 902"]
    # The headline, for pages to include alone: the algorithms' own labels (not SAC, not the variant), per comparison.
    headline = markdown.split("<!-- headline -->\n")[1].split("<!-- /headline -->")[0]
    rows = [line.strip("| ").split(" | ") for line in headline.splitlines()[2:]]
    assert [row[:3] for row in rows] == [
        ["diffrep_sac", "SAC's budget", "2 of 2"], ["diffrep_sac", "2k", "1 of 1"], ["crossq", "2k", "1 of 1"]
    ]  # fmt: skip
    assert rows[0][3:5] == row[2:4]  # all tasks and P(> SAC), as in the table at SAC's budget
    # ahead on Hopper (intervals [1.21, 1.52] and [0.91, 1.09] apart), level on Pendulum ([1.00, 1.13], [0.93, 1.07])
    assert rows[0][5] == "1 / 1 / 0" and rows[2][5] == "1 / 0 / 0"  # crossq: ahead of SAC's 200-240 at 2000 steps
    assert rows[0][6].startswith("0.45 [") and rows[2][6].startswith("0.10")  # pooled IQM of the seeds' speed ratios
    assert rows[2][3] == shorter["crossq"][1] and rows[1][6] == "–"  # diffrep_sac's speed: at its own budget only
    definitions = markdown.split("<!-- definitions -->\n")[1].split("<!-- /definitions -->")[0]
    assert "**Normalised score**" in definitions and "| task |" not in definitions


def test_a_profile_reads_every_label_at_its_read_at_steps(tmp_path):
    for seed in range(3):  # one budget: without read_at, a single comparison at 3000 env steps
        write_run(tmp_path, "Hopper-v5", "sac", seed, [1000, 2000, 3000], [50.0, 200.0 + seed, SAC_HOPPER[seed]], 100)
        write_run(tmp_path, "Hopper-v5", "diffrep_sac", seed, [1000, 2000, 3000], [50.0, 300.0, DIFFREP_HOPPER[seed]], 40)
    plain = report.write_overview(tmp_path, ["Hopper-v5"])
    assert "Normalised score at 2000 env steps:" not in plain
    markdown = report.write_overview(tmp_path, ["Hopper-v5"], read_at=[2000])
    assert table(markdown, "Normalised score at 2000 env steps:")["diffrep_sac"][0] == f"{300 / 330:.2f}" + " [0.91, 0.91]"
    summary = summarize(tmp_path, ["Hopper-v5"], ["diffrep_sac", "sac"], window=2000, read_at=[2000])
    at_steps = table(summary, "Return at equal env steps")
    assert at_steps["sac"] == ["201.0 [200.0, 202.0]", "330.0 [300.0, 360.0]"]
    windowed = table(summary, "Return, mean ± std over seeds / the last-window mean")
    # at 2000: the evaluations in (0, 2000]; at 3000 (the budget): those in (1000, 3000]
    assert windowed["diffrep_sac"] == ["300.0 ± 0.0 / 175.0 ± 0.0", f"450.0 ± {np.std(DIFFREP_HOPPER):.1f} / 375.0 ± 20.4"]


def test_a_profiles_headline_labels_join_the_algorithms_own_labels(results):
    envs = ["Hopper-v5", "Pendulum-v1"]

    def headline_rows(markdown):
        headline = markdown.split("<!-- headline -->\n")[1].split("<!-- /headline -->")[0]
        return {tuple(line.strip("| ").split(" | ")[:2]): line.split(" | ")[3] for line in headline.splitlines()[2:]}

    plain = report.write_overview(results, envs)
    assert {name for name, _ in headline_rows(plain)} == {"diffrep_sac", "crossq"} and "`overview_variants.png`" in plain
    markdown = report.write_overview(results, envs, headline=["diffrep_sac_frozen"])
    rows = headline_rows(markdown)
    assert {name for name, _ in rows} == {"diffrep_sac", "crossq", "diffrep_sac_frozen"}
    at_budget = table(markdown, "Normalised score at SAC's budget (2000 / 3000 env steps):")
    assert rows["diffrep_sac_frozen", "SAC's budget"] == at_budget["diffrep_sac_frozen"][2]  # its all-tasks cell
    # every label is in overview.png and curves.png now: no *_variants figures (and none left from before)
    assert "`overview_variants.png`" not in markdown and "`curves_variants.png`" not in markdown
    assert not (results / "overview_variants.png").exists() and not (results / "curves_variants.png").exists()


def test_summarize_writes_the_overview_or_warns_without_rliable(tmp_path, monkeypatch):
    write_run(tmp_path, "Pendulum-v1", "sac", 0, [1000, 2000], [-1000.0, -200.0], 100)
    calls = []
    monkeypatch.setattr(report, "write_overview", lambda *args: calls.append(args))
    summarize(tmp_path, ["Pendulum-v1"], ["sac"], window=1000)
    assert calls == [(tmp_path, ["Pendulum-v1"], ["sac"], (), ())]
    monkeypatch.undo()
    monkeypatch.setitem(sys.modules, "rliable", None)  # the real overview, without rliable
    with pytest.warns(UserWarning, match=r"overview.md and its figures not written.*sb3-diffrep\[results\]"):
        summarize(tmp_path, ["Pendulum-v1"], ["sac"], window=1000)
    assert (tmp_path / "summary.md").exists()


def test_a_task_where_sac_does_not_beat_the_zero_point_has_no_score(tmp_path):
    for seed in range(3):  # SAC's 10 is under 5% of diffrep_sac's 1000 above Z = 0
        write_run(tmp_path, "Hopper-v5", "sac", seed, [1000, 2000], [5.0, 10.0], 100)
        write_run(tmp_path, "Hopper-v5", "diffrep_sac", seed, [1000, 2000], [5.0, 1000.0], 50)
    markdown = report.write_overview(tmp_path, ["Hopper-v5"])
    assert "| Hopper-v5 | sac | – | – | – | – | none: R_SAC − Z is under 5% of the best label's |" in markdown
    assert not (tmp_path / "overview.png").exists() and (tmp_path / "curves.png").exists()


def test_rliable_agrees_with_the_summary_statistics():
    # rliable's IQM is scipy's 25% trimmed mean, the summary's (stats.interquartile_mean) and report.iqm's
    rng = np.random.default_rng(0)
    for size in (1, 3, 4, 5, 10, 12):
        values = rng.normal(100, 30, size)
        assert metrics.aggregate_iqm(values[:, None]) == pytest.approx(interquartile_mean(values))
        assert report.iqm(values) == pytest.approx(interquartile_mean(values))
    matrix = rng.normal(0, 1, (3, 4))  # runs x tasks: pooled, as the overview's IQM over all tasks
    assert report.iqm(matrix) == pytest.approx(metrics.aggregate_iqm(matrix))
    assert report.iqm(matrix, axis=0) == pytest.approx(interquartile_mean(matrix, axis=0))
    # one task's interval: rliable's stratified bootstrap over seeds is the summary's percentile bootstrap (scipy);
    # seeded alike they draw the same resamples, else they differ by Monte-Carlo error only
    for size in (3, 5, 10):
        values = rng.normal(100, 30, size)
        np.random.seed(0)
        points, intervals = library.get_interval_estimates(
            {"x": values[:, None]}, lambda scores: np.array([metrics.aggregate_iqm(scores)]), reps=2000
        )
        iqm, low, high = interquartile_mean_ci(values)
        assert points["x"][0] == pytest.approx(iqm)
        assert intervals["x"].ravel() == pytest.approx([low, high], abs=0.05 * np.ptp(values))
        assert report.bootstrap([values], report.iqm)[:, 0] == pytest.approx([iqm, low, high], abs=0.05 * np.ptp(values))


def test_one_colour_per_algorithm_and_line_styles_per_variant():
    names = ["diffrep_sac", "sac", "diffrep_sac_loop2024", "sac_loop2024", "crossq", "diffrep_crossq_pretrain5k", "mine"]
    style = styles(names)
    assert [family(name) for name in names] == [
        "diffrep_sac",
        "sac",
        "diffrep_sac",
        "sac",
        "crossq",
        "diffrep_crossq",
        "mine",
    ]
    assert family("sac@0123abcd") == "sac"
    for name in names[:-1]:
        assert (style[name]["color"], style[name]["marker"]) == FAMILIES[family(name)]
    assert (
        style["diffrep_sac"]["linestyle"] == "-" and style["diffrep_sac"]["markerfacecolor"] == style["diffrep_sac"]["color"]
    )
    assert style["diffrep_sac_loop2024"]["linestyle"] != "-" and style["diffrep_sac_loop2024"]["markerfacecolor"] == "white"
    colours, markers = zip(*FAMILIES.values(), strict=True)
    assert len(set(colours)) == len(set(markers)) == len(FAMILIES)
    assert styles(["diffrep_sac", "sac"])["sac"] == style["sac"]  # the same in every figure


def test_without_rliable_the_error_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "rliable", None)
    with pytest.raises(ImportError, match=r"pip install 'sb3-diffrep\[results\]'"):
        report.rliable()
