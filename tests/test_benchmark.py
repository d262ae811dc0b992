"""The benchmark end to end at a tiny budget: CSVs, curves, summary, resumability, throughput mode."""

import numpy as np
import pytest

from sb3_diffrep.benchmark import PROFILES, interquartile_mean_ci, main, merge_kwargs, zoo_entry
from sb3_diffrep.benchmark.config import ZooEntry
from sb3_diffrep.throughput import main as throughput_main
from tests.helpers import run_folder


def constructor_kwargs(entry):
    """(constructor keyword arguments, env definition) of a YAML entry, as the zoo preprocesses it."""
    preprocessed = ZooEntry("benchmark", "Pendulum-v1", entry)
    stack = {"frame_stack": int(preprocessed.frame_stack)} if preprocessed.frame_stack else {}
    return dict(preprocessed.hyperparams), {**preprocessed.env_kwargs, **stack}


def test_entries_per_algorithm():
    # ours from the shipped YAML, the baselines from rl_zoo3 (v4 entry for a v5 task)
    assert zoo_entry("diffrep_sac", "HalfCheetah-v5")["learning_starts"] == 10000
    assert zoo_entry("sac", "HalfCheetah-v5")["learning_starts"] == 10000
    assert zoo_entry("crossq", "Hopper-v5")["policy_delay"] == 3
    kwargs, env_kwargs = constructor_kwargs(zoo_entry("diffrep_sac", "Ant-v5"))
    assert env_kwargs == {"include_cfrc_ext_in_observation": False} and "env_kwargs" not in kwargs
    kwargs, _ = constructor_kwargs(zoo_entry("crossq", "HalfCheetah-v5"))
    assert kwargs["policy_kwargs"]["net_arch"]["qf"] == [2048, 2048]
    assert PROFILES["paper"].seeds == 4 and set(PROFILES["paper"].envs.values()) == {200_000}


def test_iqm_ci():
    iqm, low, high = interquartile_mean_ci(np.array([1.0, 2.0, 3.0, 4.0, 100.0]))
    assert iqm == pytest.approx(3.0) and low <= iqm <= high


def test_benchmark_end_to_end(tmp_path, capsys):
    args = ["--algos", "diffrep_sac", "sac", "--envs", "Pendulum-v1", "--steps", "200", "--seeds", "3"]
    args += ["--eval-freq", "100", "--eval-episodes", "1", "--window", "100", "--out", str(tmp_path), "--threads", "1"]
    main(args)
    runs = {algo: run_folder(tmp_path / "runs", algo) for algo in ("diffrep_sac", "sac")}
    for algo in ("diffrep_sac", "sac"):
        for seed in range(3):
            table = np.genfromtxt(runs[algo] / f"seed{seed}.csv", delimiter=",", names=True)
            assert list(table["step"]) == [100, 200]
            assert np.all(table["env_steps_per_s"] > 0) and np.all(table["peak_memory_mb"] > 0)
            assert (runs[algo] / f"seed{seed}.done").exists()
    assert (tmp_path / "curves.png").stat().st_size > 0  # the overview's figures ([results], installed with [tests])
    summary = (tmp_path / "summary.md").read_text()
    assert "| diffrep_sac | 3 |" in summary and "| sac | 3 |" in summary and "[" in summary
    # a second call skips finished runs; an interrupted one (no .done marker) is run again
    finished = (runs["sac"] / "seed0.csv").stat().st_mtime_ns
    (runs["sac"] / "seed1.done").unlink()
    main(args)
    assert (runs["sac"] / "seed0.csv").stat().st_mtime_ns == finished
    assert (runs["sac"] / "seed1.done").exists()


def test_throughput_mode_compares_configurations(capsys):
    argv = ["--algos", "sac", "--envs", "Pendulum-v1", "--steps", "4", "--rounds", "2", "--warmup", "110"]
    throughput_main([*argv, "--compare", "interval2=dict(representation_interval=2, policy_kwargs=dict(rff_dim=16))"])
    out = capsys.readouterr().out
    labels = [line.strip("|").split("|")[0].strip() for line in out.splitlines() if line.startswith("| ")]
    assert labels[1:] == ["sac", "interval2"]  # header first
    with pytest.raises(SystemExit):
        throughput_main([*argv, "--compare", "dict(representation_interval=2)"])
    with pytest.raises(ValueError, match="'sac' is already an algorithm"):
        throughput_main([*argv, "--compare", "sac=dict()"])


def test_throughput_mode(capsys):
    # 62 steps in 3 rounds: 20 per round, 60 timed steps per algorithm
    throughput_main(["--algos", "diffrep_sac", "sac", "--envs", "Pendulum-v1", "--steps", "62", "--warmup", "110"])
    out = capsys.readouterr().out
    assert "Pendulum-v1: 60 timed env steps each, 3 alternating rounds" in out
    rows = {}
    for line in out.splitlines():
        cells = [cell.strip() for cell in line.strip("|").split("|")]
        if len(cells) == 3 and cells[0] in ("diffrep_sac", "sac"):
            rows[cells[0]] = (float(cells[1]), float(cells[2]))
    assert rows.keys() == {"diffrep_sac", "sac"}
    (speed, ratio), (sac_speed, sac_ratio) = rows["diffrep_sac"], rows["sac"]
    assert all(np.isfinite(value) and value > 0 for value in (speed, sac_speed, ratio))
    assert sac_ratio == 1.0
    # the ratio is diffrep_sac's speed over SAC's, up to the rounding of the printed values (0.05 steps/s, 0.005)
    low, high = (speed - 0.05) / (sac_speed + 0.05), (speed + 0.05) / (sac_speed - 0.05)
    assert low - 0.005 <= ratio <= high + 0.005


def test_overrides_merge_policy_kwargs():
    base = {"learning_rate": 1e-3, "policy_kwargs": {"net_arch": [64], "score_model": "energy"}}
    merged = merge_kwargs(base, {"policy_kwargs": {"score_model": "bilinear"}, "representation_updates": 2})
    assert merged == {
        "learning_rate": 1e-3,
        "representation_updates": 2,
        "policy_kwargs": {"net_arch": [64], "score_model": "bilinear"},
    }
    assert base["policy_kwargs"]["score_model"] == "energy"


def test_labelled_diffrep_runs_share_the_summary(tmp_path):
    common = ["--envs", "Pendulum-v1", "--steps", "150", "--seeds", "1", "--eval-freq", "150", "--eval-episodes", "1"]
    common += ["--window", "150", "--out", str(tmp_path), "--threads", "1"]
    main(["--algos", "diffrep_sac", "sac", *common])
    main(["--algos", "diffrep_sac", "--diffrep-name", "bilinear", *common])
    bilinear_csv = run_folder(tmp_path / "runs", "bilinear") / "seed0.csv"
    before = bilinear_csv.read_text()
    main(["--algos", "diffrep_sac", "--diffrep-name", "bilinear", *common])  # skipped: done
    assert bilinear_csv.read_text() == before
    with pytest.raises(SystemExit, match=r"1 run\(s\) did not finish:\n.*bilinear@.*unexpected keyword argument 'oops'"):
        main(["--algos", "diffrep_sac", "--diffrep-name", "bilinear", "--diffrep-kwargs", "dict(oops=1)", *common])
    main(["--algos", "sac", "--baseline-suffix", "_temp", "--baseline-kwargs", "dict(ent_coef='auto_0.1')", *common])
    main(["--algos", "sac", *common[:1], "InvertedPendulum-v5", *common[2:]])  # another env: Pendulum's section stays
    summary = (tmp_path / "summary.md").read_text()
    inverted_pendulum, pendulum = summary.split("## Pendulum-v1")  # in alphabetical order (no profile)
    for label in ("diffrep_sac", "sac", "bilinear", "sac_temp"):
        assert f"| {label} | 1 |" in pendulum
    assert "| sac | 1 |" in inverted_pendulum and "bilinear" not in inverted_pendulum
    with pytest.raises(SystemExit):
        main(["--algos", "diffrep_sac", "sac", "--diffrep-name", "sac", *common])


def test_pomdp_task_runs_under_the_same_wrappers(tmp_path):
    # the POMDP entry stacks 3 frames for every algorithm; the baseline takes its task's zoo entry
    assert zoo_entry("sac", "Hopper-MaskedVel-v5") == zoo_entry("sac", "Hopper-v5")
    _, env_kwargs = constructor_kwargs(zoo_entry("diffrep_sac", "Hopper-MaskedVel-v5"))
    assert env_kwargs == {"frame_stack": 3}
    args = ["--algos", "diffrep_sac", "sac", "--envs", "Hopper-MaskedVel-v5", "--steps", "120", "--seeds", "1"]
    main([*args, "--eval-freq", "120", "--eval-episodes", "1", "--window", "120", "--out", str(tmp_path), "--threads", "1"])
    for algo in ("diffrep_sac", "sac"):
        assert (run_folder(tmp_path / "runs", algo, "Hopper-MaskedVel-v5") / "seed0.done").exists()
    assert PROFILES["pomdp"].envs.keys() == {
        "HalfCheetah-MaskedVel-v5",
        "Hopper-MaskedVel-v5",
        "Walker2d-MaskedVel-v5",
        "Ant-MaskedVel-v5",
    }


def test_final_step_is_evaluated_once(tmp_path):
    # 250 steps with an evaluation every 100: evaluations at 100, 200 and the final step 250 (the "final return")
    args = ["--algos", "sac", "--envs", "Pendulum-v1", "--steps", "250", "--seeds", "1", "--eval-freq", "100"]
    main([*args, "--eval-episodes", "1", "--window", "100", "--out", str(tmp_path), "--threads", "1"])
    table = np.genfromtxt(run_folder(tmp_path / "runs", "sac") / "seed0.csv", delimiter=",", names=True)
    assert list(table["step"]) == [100, 200, 250]


def test_task_overrides_of_a_label():
    from sb3_diffrep.benchmark.config import task_entry

    shipped = zoo_entry("diffrep_sac", "Hopper-MaskedVel-v5")
    assert task_entry(zoo_entry("sac", "Hopper-v5"), "Hopper-MaskedVel-v5")["frame_stack"] == shipped["frame_stack"] == 3
    assert "frame_stack" not in task_entry(shipped, "Hopper-MaskedVel-v5", {"frame_stack": None})
    assert task_entry(shipped, "Hopper-MaskedVel-v5", {"frame_stack": 5})["frame_stack"] == 5
    with pytest.raises(ValueError, match=r"task keys must be among .*'learning_rate'"):
        task_entry(shipped, "Hopper-MaskedVel-v5", {"learning_rate": 1e-3})


def test_seed_option_runs_exactly_those_seeds_and_summarize_rebuilds_the_summary(tmp_path):
    # --seed 1 alone writes what seed 1 of a full campaign writes; --summarize rebuilds a deleted summary from the runs
    common = ["--algos", "sac", "--baseline-kwargs", "dict(policy_kwargs=dict(net_arch=[16]), batch_size=32)"]
    common += ["--envs", "Pendulum-v1", "--steps", "200", "--eval-freq", "100", "--eval-episodes", "1", "--threads", "1"]
    main([*common, "--seeds", "2", "--out", str(tmp_path / "full")])
    main([*common, "--seed", "1", "--out", str(tmp_path / "split")])
    runs = {name: run_folder(tmp_path / name / "runs", "sac") for name in ("full", "split")}
    assert runs["full"].name == runs["split"].name  # the seed is not part of a run's settings digest
    assert sorted(path.name for path in runs["split"].glob("*.csv")) == ["seed1.csv"]
    columns = ["step", "eval_return_mean", "eval_return_std"]
    tables = [np.genfromtxt(runs[name] / "seed1.csv", delimiter=",", names=True)[columns] for name in ("full", "split")]
    assert tables[0].tolist() == tables[1].tolist()
    summary, curves = tmp_path / "full" / "summary.md", tmp_path / "full" / "curves.png"
    before = summary.read_text()
    summary.unlink()
    curves.unlink()
    main(["--summarize", "--out", str(tmp_path / "full")])
    assert summary.read_text() == before and curves.stat().st_size > 0
    assert not list((tmp_path / "full").glob(".*.tmp"))  # written atomically: no temporary file left


@pytest.mark.parametrize(
    "argv, problem",
    [
        (["--see", "1"], "unrecognized arguments: --see"),  # no abbreviation of --seeds
        (["--seed", "1", "--seeds", "2"], "not both"),
        (["--seed", "-1"], "argument --seed: expected an int >= 0, got -1"),
        # a zero fell back to the profile's value (--steps 0 trained the default 100K), a negative one failed late
        (["--steps", "0", "--algos", "sac"], "argument --steps: expected an int >= 1, got 0"),
        (["--seeds", "0", "--algos", "sac"], "argument --seeds: expected an int >= 1, got 0"),
        (["--eval-freq", "0"], "argument --eval-freq: expected an int >= 1, got 0"),
        (["--eval-episodes", "0"], "argument --eval-episodes: expected an int >= 1, got 0"),
        (["--window", "0"], "argument --window: expected an int >= 1, got 0"),
        (["--checkpoint-freq", "-5"], "argument --checkpoint-freq: expected an int >= 0, got -5"),
        (["--jobs", "two"], "argument --jobs: expected an int >= 1, got 'two'"),
        (["--summarize"], "no runs"),
        (["--algos", "sac", "sac"], "gives the label(s) ['sac'] twice"),  # was: "--diffrep-name ... of a baseline"
        (["--algos", "diffrep_sac", "sac", "--diffrep-name", "sac"], "--diffrep-name 'sac' is also a baseline's label"),
    ],
)
def test_seed_options_refuse_what_they_cannot_mean(tmp_path, capsys, argv, problem):
    with pytest.raises(SystemExit):
        main([*argv, "--envs", "Pendulum-v1", "--out", str(tmp_path)])
    assert problem in capsys.readouterr().err


def _write_run(folder, seed, steps, returns):
    """A finished run's CSV (the columns the summary reads) and its ``.done`` marker."""
    folder.mkdir(parents=True, exist_ok=True)
    rows = ["step,eval_return_mean,eval_return_std,wall_time_s,env_steps_per_s,peak_memory_mb,eval_success_rate"]
    rows += [f"{step},{value},0,{step / 10},10,1,nan" for step, value in zip(steps, returns, strict=True)]
    (folder / f"seed{seed}.csv").write_text("\n".join(rows) + "\n")
    (folder / f"seed{seed}.done").touch()


def test_price_of_partial_observability(tmp_path):
    from sb3_diffrep.benchmark.stats import ratio_of_means_ci
    from sb3_diffrep.benchmark.summary import price_of_partial_observability

    out, reference = tmp_path / "pomdp", tmp_path / "standard"
    for seed, final in enumerate([100.0, 200.0]):
        _write_run(out / "runs" / "Hopper-MaskedVel-v5" / "sac@00000001", seed, [5000, 10000], [50.0, final])
    for seed, value in enumerate([300.0, 400.0, 500.0]):  # read at the masked runs' last step, 10000
        _write_run(reference / "runs" / "Hopper-v5" / "sac@00000002", seed, [5000, 15000], [value - 100, value + 100])
    _write_run(reference / "runs" / "Hopper-v5" / "crossq@00000003", 0, [5000], [1.0])  # never reaches 10000: not a reference
    _write_run(out / "runs" / "Hopper-MaskedVel-v5" / "crossq@00000004", 0, [5000, 10000], [1.0, 2.0])
    lines = price_of_partial_observability(out, reference, ["Hopper-MaskedVel-v5", "Pendulum-v1"], ["sac", "crossq"])
    rows = [line for line in lines if line.startswith("| Hopper")]
    ratio, low, high = ratio_of_means_ci(np.array([100.0, 200.0]), np.array([300.0, 400.0, 500.0]))
    assert ratio == pytest.approx(150 / 400) and low <= ratio <= high
    assert rows == [
        f"| Hopper-MaskedVel-v5 | sac | sac (not recorded) | 2/3 | 10000 | 150.0 ± 50.0 | 400.0 ± 81.6 | "
        f"0.38 [{low:.2f}, {high:.2f}] |"
    ]
    with pytest.raises(ValueError, match="must be > 0"):
        ratio_of_means_ci(np.array([1.0, 2.0]), np.array([-1.0, -2.0]))
    # A positive mean over a seed <= 0: resamples of the denominator reach a mean <= 0, so there is no interval.
    ratio, low, high = ratio_of_means_ci(np.array([100.0, 200.0]), np.array([-2.0, 400.0, 420.0]))
    assert ratio == pytest.approx(150 / (818 / 3)) and np.isnan(low) and np.isnan(high)
    assert not np.isnan(ratio_of_means_ci(np.array([100.0, 200.0]), np.array([2.0, 400.0, 420.0]))[1])
    # A label of a longer budget also gets its price at the task's shorter budgets (CrossQ's 20K beside 50K runs).
    masked, full = out / "runs" / "Walker2d-MaskedVel-v5", reference / "runs" / "Walker2d-v5"
    _write_run(masked / "crossq@00000005", 0, [5000, 10000], [1.0, 2.0])
    _write_run(masked / "sac@00000006", 0, [5000, 10000, 20000], [1.0, 30.0, 40.0])
    _write_run(full / "sac@00000007", 0, [5000, 20000], [50.0, 80.0])  # 60 at 10000
    lines = price_of_partial_observability(out, reference, ["Walker2d-MaskedVel-v5"], ["sac", "crossq"])
    assert [line.rstrip(" |").split(" | ")[4:8] for line in lines if line.startswith("| Walker2d")] == [
        ["10000", "30.0 ± 0.0", "60.0 ± 0.0", "0.50 –"],
        ["20000", "40.0 ± 0.0", "80.0 ± 0.0", "0.50 –"],
    ]


def test_the_price_compares_runs_of_the_same_settings_whatever_their_label(tmp_path):
    import json

    from sb3_diffrep.benchmark.summary import price_of_partial_observability

    def run(folder, settings, final, algorithm="DiffRepSAC"):
        _write_run(folder, 0, [5000, 10000], [1.0, final])
        (folder / "seed0.json").write_text(json.dumps(dict(algorithm=algorithm, settings=settings)))

    out, reference = tmp_path / "pomdp", tmp_path / "standard"
    masked, full = out / "runs" / "Hopper-MaskedVel-v5", reference / "runs" / "Hopper-v5"
    # The fully observed entry of the same label trains ψ with the critic too; another label has the masked settings.
    run(masked / "diffrep_sac@00000001", dict(frame_stack="3", env_kwargs="{}", lr="1"), 50.0)
    run(full / "diffrep_sac@00000002", dict(frame_stack="None", lr="1", critic_trains_psi="True"), 400.0)
    run(full / "diffrep_sac_detached@00000003", dict(frame_stack="None", env_kwargs="{'x': 1}", lr="1"), 100.0)
    run(full / "sac_twin@00000004", dict(frame_stack="None", lr="1"), 1000.0, algorithm="SAC")  # not the same algorithm
    # No folder of the same settings: the same label's, with what differs named (masked / fully observed).
    run(masked / "sac@00000005", dict(frame_stack="3", lr="3"), 30.0, algorithm="SAC")
    run(full / "sac@00000006", dict(frame_stack="None", lr="2", tau="0.01"), 60.0, algorithm="SAC")
    run(masked / "td3@00000007", dict(lr="1"), 1.0, algorithm="TD3")  # no match and no label of its own: left out
    lines = price_of_partial_observability(out, reference, ["Hopper-MaskedVel-v5"], ["diffrep_sac", "sac", "td3"])
    assert [line.split(" | ")[1:3] + line.rstrip(" |").split(" | ")[-1:] for line in lines if line.startswith("| Hopper")] == [
        ["diffrep_sac", "diffrep_sac_detached (same)", "0.50 –"],
        ["sac", "sac (differ: lr: 3 / 2, tau: – / 0.01)", "0.50 –"],
    ]


def test_a_profiles_file_of_ones_own_runs_and_bad_files_are_named(tmp_path, capsys):
    from sb3_diffrep.benchmark.profiles import PROFILES, REFERENCE_LOOP_2024, load_profiles

    # the shipped file's 2024 loop is the reference code's (REFERENCE_SAC_KWARGS less gamma), wherever it is spelled out
    assert PROFILES["standard"].labels["diffrep_sac_loop2024"].overrides == REFERENCE_LOOP_2024
    assert PROFILES["paper"].algo_overrides["diffrep_sac"] == {**REFERENCE_LOOP_2024, "critic_trains_psi": False}
    assert PROFILES["pomdp"].budget("ppo_lstm", "Ant-MaskedVel-v5") == 200_000
    assert PROFILES["paper_budget"].headline == ("diffrep_sac_critic_psi",)  # a tuple, as read_at and algos
    path = tmp_path / "mine.yml"
    path.write_text(
        "tiny:\n  envs: {Pendulum-v1: 120}\n  seeds: 1\n  eval_freq: 60\n  eval_episodes: 1\n  window: 60\n  labels:\n"
        "    sac_small: {algo: sac, overrides: {batch_size: 32, policy_kwargs: {net_arch: [16]}}, description: mine}\n"
    )
    main(["--profile-file", str(path), "--profile", "tiny", "--out", str(tmp_path / "out"), "--threads", "1"])
    record = (run_folder(tmp_path / "out" / "runs", "sac_small") / "seed0.json").read_text()
    assert '"label_description": "mine"' in record and '"batch_size": "32"' in record
    with pytest.raises(SystemExit):
        main(["--profile-file", str(path), "--profile", "standard", "--out", str(tmp_path / "out")])
    assert "--profile 'standard' is not one of ['tiny']" in capsys.readouterr().err
    head = "p:\n  envs: {Pendulum-v1: 1}\n  seeds: 1\n  eval_freq: 1\n  eval_episodes: 1\n  window: 1\n"
    for text, problem in [
        (head + "  seed: 2\n", "'seed'"),  # not a profile key
        (head + "  labels: {x: {algo: sac, lr: 1}}\n", "label 'x'"),  # not a label key
        (head + "  labels: {x: {algo: sac, entry: y}}\n", "entry 'y' is not one of"),
        (head + "  labels: {x: {algo: sac, drop_keys: ent_coef}}\n", "drop_keys must be a list, got 'ent_coef'"),
        (head + "  labels: {x: {algo: sac, overrides: }}\n", "overrides must be a mapping, got None"),
        (head + "  algos: sac\n", "algos must be a list"),
        (
            head + "  labels: {x: {algo: sac}}\n  headline: [y]\n",
            r"headline names \['y'\], not labels of the profile \(\['x'\]\)",
        ),
        (head + "  headline: x\n", "headline must be a list"),
        ("p:\n  seeds: 1\n", "a profile is a mapping with envs"),
    ]:
        path.write_text(text)
        with pytest.raises(ValueError, match=rf"mine\.yml: profile 'p'.*{problem}"):
            load_profiles(path)
