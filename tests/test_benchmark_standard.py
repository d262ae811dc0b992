"""The standard profile: its runs and budgets, each label's settings, the SAC control, and the summary statistics."""

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch as th
from sb3_contrib import CrossQ
from stable_baselines3 import SAC

from sb3_diffrep.benchmark import CSV_FIELDS, PROFILES, summarize
from sb3_diffrep.benchmark.algorithms import RunIntervalSAC
from sb3_diffrep.benchmark.cli import build_parser, plan_runs, select_labels
from sb3_diffrep.benchmark.spec import prepare_run
from sb3_diffrep.benchmark.stats import area_under_curve, interquartile_mean_ci
from sb3_diffrep.diffrep_sac import REFERENCE_SAC_KWARGS, DiffRepSAC

ENVS = ["HalfCheetah-v5", "Hopper-v5", "Walker2d-v5", "Ant-v5"]


def profile_tasks(name, *extra):
    parser = build_parser()
    args = parser.parse_args(["--profile", name, *extra])
    profile = PROFILES[name]
    return plan_runs(args, profile, select_labels(args, profile, parser))


def standard_tasks(*extra):
    return profile_tasks("standard", *extra)


def test_committed_runs_are_found_by_the_settings_of_today():
    # every run on record in docs/results is filed under the digest of its settings: a label whose settings changed
    # since (a new default, an edited entry) would find no finished runs here and fail, while its old runs stay
    results = Path(__file__).parents[1] / "docs" / "results"
    standard = standard_tasks("--out", str(results / "standard"))
    assert sum(task.done for task in standard) >= 110
    full_grid = ("diffrep_sac", "sac", "crossq", "diffrep_sac_loop2024", "sac_loop2024", "diffrep_sac_psi_detached")
    assert all(task.done for task in standard if task.name in full_grid)
    assert all(task.done for task in standard if task.name in ("diffrep_td3", "td3") and task.env_id != "Ant-v5")
    # the one-seed DiffRepCrossQ variants, run before their labels existed, are found under them
    one_seed = ("diffrep_crossq_pretrain5k_rff32_int3", "diffrep_crossq_pretrain5k_e2e")
    on_record = {task.name for task in standard if task.done and task.seed == 0 and task.env_id == "HalfCheetah-v5"}
    assert on_record >= set(one_seed)
    assert sum(task.done for task in profile_tasks("quick", "--out", str(results / "quick"))) >= 12
    pomdp = profile_tasks("pomdp", "--out", str(results / "pomdp"))  # ran on b935576, migrated: today's digests
    assert all(task.done for task in pomdp if task.name in ("diffrep_sac", "sac")) and sum(task.done for task in pomdp) >= 30


@pytest.mark.parametrize(
    "name, kwargs", [("diffrep_sac_psi_detached", "dict()"), ("diffrep_sac_frozen_psi", "dict(representation_updates=0)")]
)
def test_quick_ablations_with_psi_detached_can_be_rerun(name, kwargs):
    # the quick Reacher-v5 ablations were made before the shipped entry set critic_trains_psi ([bench]): --diffrep-drop
    # gives their settings again (the library default, so the same folder); without it they are other runs
    results = Path(__file__).parents[1] / "docs" / "results" / "quick"
    command = ["--out", str(results), "--envs", "Reacher-v5", "--algos", "diffrep_sac", "--diffrep-name", name]
    command += ["--diffrep-kwargs", kwargs]
    tasks = profile_tasks("quick", *command, "--diffrep-drop", "critic_trains_psi")
    assert all(task.done for task in tasks) and len(tasks) == 3
    others = profile_tasks("quick", *command)
    assert not any(task.done for task in others) and others[0].settings["critic_trains_psi"] == "True"


def test_standard_profile_runs_and_budgets():
    budgets = {(task.env_id, task.name): task.steps for task in standard_tasks()}
    ablations = ("diffrep_sac_loop2024", "diffrep_sac_psi_detached", "diffrep_sac_frozen_psi")
    sac_labels = ("diffrep_sac", *ablations, "sac_loop2024", "sac")
    expected = {(env, label): 50_000 for env in ENVS for label in sac_labels}
    crossq_labels = ("crossq", "diffrep_crossq", "diffrep_crossq_pretrain5k", "diffrep_crossq_pretrain5k_rff32_int3")
    expected |= {(env, label): 20_000 for env in ENVS for label in (*crossq_labels, "td3", "diffrep_td3")}
    expected |= {("HalfCheetah-v5", "crossq_zoo"): 20_000, ("HalfCheetah-v5", "diffrep_crossq_pretrain5k_e2e"): 20_000}
    assert budgets == expected
    tasks = standard_tasks()
    assert len(tasks) == 3 * len(expected) and {task.seed for task in tasks} == {0, 1, 2}
    assert {(task.eval_freq, task.eval_episodes, task.checkpoint_freq) for task in tasks} == {(5000, 10, 5000)}
    assert {task.name for task in standard_tasks("--labels", "crossq_zoo", "sac", "--envs", "Hopper-v5")} == {"sac"}
    # --steps sets the budget of every run, not the envs a label runs on
    short = standard_tasks("--labels", "crossq_zoo", "sac", "--steps", "300", "--seeds", "1")
    assert sorted((task.env_id, task.name) for task in short if task.name == "crossq_zoo") == [
        ("HalfCheetah-v5", "crossq_zoo")
    ]
    assert len(short) == 5 and {task.steps for task in short} == {300}


def settings(label, env_id="HalfCheetah-v5", steps=50_000):
    prepared = prepare_run(PROFILES["standard"].labels[label], env_id, 0, steps)
    return prepared, prepared.kwargs


def test_standard_label_settings():
    zoo_loop = dict(ent_coef="auto", target_update_interval=1, batch_size=256, learning_starts=10_000)
    loop2024 = dict(ent_coef="auto_0.1", target_update_interval=2, batch_size=256, learning_starts=12_500)  # 25K capped
    shipped = zoo_loop | dict(critic_trains_psi=True)  # the shipped entry: rl_zoo3's SAC loop, the critic trains ψ
    for env_id in ENVS:
        prepared, kwargs = settings("diffrep_sac", env_id)
        assert prepared.label.algorithm_class is DiffRepSAC and shipped.items() <= kwargs.items()
        assert prepared.new_model().critic_trains_psi
    prepared, kwargs = settings("diffrep_sac_loop2024")  # the 2024 reference code's loop, ψ detached (0.1.x)
    assert prepared.label.algorithm_class is DiffRepSAC and loop2024.items() <= kwargs.items()
    assert "critic_trains_psi" not in kwargs and not prepared.new_model().critic_trains_psi
    prepared, kwargs = settings("sac_loop2024")  # SB3's SAC with the same loop
    assert prepared.label.algorithm_class is RunIntervalSAC and loop2024.items() <= kwargs.items()
    assert "policy_kwargs" not in kwargs
    for label, setting in [("diffrep_sac_psi_detached", dict()), ("diffrep_sac_frozen_psi", dict(representation_updates=0))]:
        prepared, kwargs = settings(label)  # ψ out of the critic's gradient (library default), the shipped loop kept
        assert prepared.label.algorithm_class is DiffRepSAC and (zoo_loop | setting).items() <= kwargs.items()
        assert "critic_trains_psi" not in kwargs and not prepared.new_model().critic_trains_psi
    prepared, kwargs = settings("sac")
    assert prepared.label.algorithm_class is SAC and kwargs["learning_starts"] == 10_000 and "ent_coef" not in kwargs
    prepared, kwargs = settings("crossq", steps=20_000)
    assert "net_arch" not in kwargs.get("policy_kwargs", {}) and kwargs["policy_delay"] == 3
    assert kwargs["learning_starts"] == 5000
    critic_widths = {layer.out_features for layer in prepared.new_model().critic.modules() if isinstance(layer, th.nn.Linear)}
    assert critic_widths == {1024, 1}  # CrossQ's own default critic
    prepared, kwargs = settings("crossq_zoo", steps=20_000)
    assert prepared.label.algorithm_class is CrossQ and kwargs["policy_kwargs"]["net_arch"]["qf"] == [2048, 2048]
    for label in PROFILES["standard"].labels:  # the shipped Ant-v5 entry's 27-dim observation for every algorithm
        assert settings(label, "Ant-v5", 1000)[0].env.observation_space.shape == (27,)


def widths(model):
    return [layer.out_features for layer in model.policy.modules() if isinstance(layer, th.nn.Linear)]


def test_explicit_crossq_default_widths_are_the_class_default():
    # the pre-training labels name DiffRepCrossQ's default widths (as their runs recorded them); same networks
    default, _ = settings("diffrep_crossq", steps=20_000)
    explicit, kwargs = settings("diffrep_crossq_pretrain5k", steps=20_000)
    assert kwargs["policy_kwargs"]["net_arch"] == {"pi": [256, 256], "qf": [1024, 1024]}
    assert widths(explicit.new_model()) == widths(default.new_model())


def test_paper_profile_keeps_the_reference_loop():
    parser = build_parser()
    args = parser.parse_args(["--profile", "paper", "--envs", "Hopper-v5", "--seeds", "1"])
    labels = select_labels(args, PROFILES["paper"], parser)
    loop = {key: value for key, value in REFERENCE_SAC_KWARGS["neurips2024"].items() if key != "gamma"}
    prepared = prepare_run(labels["diffrep_sac"], "Hopper-v5", 0, 200_000)
    assert loop.items() <= prepared.kwargs.items() and prepared.kwargs["learning_starts"] == 25_000
    assert prepared.kwargs["critic_trains_psi"] is False  # as the paper's runs, not the shipped entry's [bench] setting
    prepared = prepare_run(labels["sac"], "Hopper-v5", 0, 200_000)  # the baselines keep their zoo entries
    assert prepared.kwargs["learning_starts"] == 10_000 and "ent_coef" not in prepared.kwargs


@pytest.mark.parametrize("interval", [1, 2, 3])
def test_run_interval_sac_counts_target_updates_over_the_run(interval):
    kwargs = dict(learning_starts=50, batch_size=16, policy_kwargs=dict(net_arch=[8]), target_update_interval=interval)
    model = RunIntervalSAC("MlpPolicy", "Pendulum-v1", seed=0, **kwargs)
    model.learn(60)
    moved = []
    for _ in range(6):  # one gradient step per call, as at train_freq=1: SB3's SAC would move the targets every time
        before = [parameter.clone() for parameter in model.critic_target.parameters()]
        index = model._n_updates
        model.train(1, batch_size=16)
        changed = any(not th.equal(b, a) for b, a in zip(before, model.critic_target.parameters(), strict=True))
        moved.append(changed)
        assert changed == (index % interval == 0)
    assert model.tau == 0.005 and sum(moved) == len(range(0, 6, interval))
    # several gradient steps in one call: the same run-wide schedule
    index = model._n_updates
    model.train(interval + 1, batch_size=16)
    assert model._n_updates == index + interval + 1 and model.tau == 0.005


def write_run(out, env_id, label, seed, rows, info=None):
    folder = out / "runs" / env_id / f"{label}@0123abcd"
    folder.mkdir(parents=True, exist_ok=True)
    with (folder / f"seed{seed}.csv").open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(CSV_FIELDS)
        for step, value, wall in rows:
            writer.writerow([step, value, 0.0, wall, 100.0, 500.0, float("nan")])
    (folder / f"seed{seed}.done").touch()
    if info is not None:
        (folder / f"seed{seed}.json").write_text(json.dumps(info))


def test_summary_area_steps_to_sac_final_and_wall_clock_curves(tmp_path):
    assert area_under_curve(np.array([10, 20, 40]), np.array([0.0, 10.0, 10.0])) == pytest.approx((50 + 200) / 30)
    steps = [1000, 2000, 3000]
    for seed in range(3):  # SAC's final IQM: 30
        write_run(tmp_path, "Pendulum-v1", "sac", seed, zip(steps, [10.0, 20.0, 30.0], [1, 2, 3], strict=True))
    session = {"commit": "abc123", "dirty": False, "from_step": 0}
    machines = [{"cpu": "CPU A", "cpu_capability": "AVX2"}, {"cpu": None, "cpu_capability": "AVX512"}, None]
    for seed, curve in enumerate([[10.0, 31.0, 40.0], [10.0, 35.0, 50.0], [20.0, 30.0, 35.0]]):
        sessions = [session | ({"machine": machines[seed]} if machines[seed] else {})]  # seed 2: an older record
        info = {"finished": True, "algorithm": "x.Fast", "settings": {"batch_size": "256"}, "sessions": sessions}
        write_run(tmp_path, "Pendulum-v1", "fast", seed, zip(steps, curve, [2, 4, 6], strict=True), info)
    write_run(tmp_path, "Pendulum-v1", "slow", 0, zip(steps, [0.0, 5.0, 10.0], [3, 6, 9], strict=True))
    summary = summarize(tmp_path, ["Pendulum-v1"], ["sac", "fast", "slow"], window=1000)
    table = [line.split("|") for line in summary.splitlines() if line.startswith("| ")]
    rows = {cells[1].strip(): [cell.strip() for cell in cells[2:-1]] for cells in table if len(cells) == 12}
    # columns: seeds, env steps, final, IQM, AUC, steps to SAC's final, last-window mean, env steps/s, × SAC
    assert rows["sac"][1] == "3000" and rows["sac"][5] == "3000"
    assert rows["fast"][5] == "2000"  # IQM over seeds at 2000: 31 >= 30
    assert rows["slow"][5] == "not reached" and rows["slow"][4] == "5.0 ± 0.0"
    assert "- **fast**: `x.Fast`, batch_size=256; commits: abc123; CPUs: CPU A (AVX2), unknown (AVX512)\n" in summary
    # At equal wall-clock: sac ends at 3 s, fast at 6 s, slow at 9 s; fast at 3 s is halfway to its 2nd evaluation.
    assert "| algorithm | 3 s (sac) | 6 s (fast) | 9 s (slow) |" in summary
    wall = {cells[1].strip(): [cell.strip() for cell in cells[2:-1]] for cells in table if len(cells) == 6}
    assert wall["sac"] == ["30.0 (3000)", "–", "–"]
    assert wall["fast"] == [f"{np.mean([20.5, 22.5, 25.0]):.1f} (1500)", f"{np.mean([40.0, 50.0, 35.0]):.1f} (3000)", "–"]
    assert wall["slow"] == ["0.0 (1000)", "5.0 (2000)", "10.0 (3000)"]
    assert (tmp_path / "curves.png").stat().st_size > 0  # the overview's (curves_wallclock.png: where budgets differ)


def test_steps_to_sac_final_ignores_the_warm_up(tmp_path):
    steps = [1000, 2000, 3000]
    for seed in range(3):  # SAC's final IQM: 30
        write_run(tmp_path, "Ant-v5", "sac", seed, zip(steps, [10.0, 20.0, 30.0], [1, 2, 3], strict=True))
    # The untrained policy scores 100 at the 1000-step evaluation (end of the warm-up), then learning drops it to 10.
    for label, warmup, expected in (("standing", 1000, "3000"), ("no_warmup_recorded", None, "1000")):
        settings = {"learning_starts": str(warmup)} if warmup is not None else {}
        info = {"finished": True, "algorithm": "x.Alg", "settings": settings, "sessions": []}
        for seed in range(3):
            write_run(tmp_path, "Ant-v5", label, seed, zip(steps, [100.0, 10.0, 40.0], [1, 2, 3], strict=True), info)
        summary = summarize(tmp_path, ["Ant-v5"], ["sac", label], window=1000)
        row = next(line.split("|") for line in summary.splitlines() if line.startswith(f"| {label} |"))
        assert row[7].strip() == expected


def test_labels_of_different_budgets_are_compared_at_each_budget(tmp_path):
    for seed, curve in enumerate([[10.0, 20.0, 30.0, 40.0], [20.0, 30.0, 40.0, 50.0], [0.0, 10.0, 20.0, 60.0]]):
        write_run(tmp_path, "Pendulum-v1", "long", seed, zip([1000, 2000, 3000, 4000], curve, [1, 2, 3, 4], strict=True))
    for seed, curve in enumerate([[5.0, 7.0], [9.0, 11.0]]):  # two seeds: the mean, no interval
        write_run(tmp_path, "Pendulum-v1", "short", seed, zip([1000, 2000], curve, [1, 2], strict=True))
    lines = summarize(tmp_path, ["Pendulum-v1"], ["long", "short"], window=1000).splitlines()
    header = lines.index("| algorithm | 2000 steps | 4000 steps |")
    table = {line.split(" | ")[0][2:]: line.strip("| ").split(" | ")[1:] for line in lines[header + 2 : header + 4]}

    def iqm_text(values):
        iqm, low, high = interquartile_mean_ci(np.array(values))
        return f"{iqm:.1f} [{low:.1f}, {high:.1f}]"

    assert table["long"] == [iqm_text([20.0, 30.0, 10.0]), iqm_text([40.0, 50.0, 60.0])]
    assert table["short"] == ["9.0 (mean of 2)", "–"]
    one_budget = tmp_path / "one"
    write_run(one_budget, "Pendulum-v1", "long", 0, [(1000, 1.0, 1)])
    write_run(one_budget, "Pendulum-v1", "short", 0, [(1000, 2.0, 1)])
    assert "at equal env steps" not in summarize(one_budget, ["Pendulum-v1"], ["long", "short"], window=1000)
