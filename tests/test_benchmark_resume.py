"""Benchmark runs interrupted at any point (kill -9, an exception) and resumed write an uninterrupted run's evaluations."""

import dataclasses
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

import sb3_diffrep.benchmark.runner as resume_module
from sb3_diffrep.benchmark import CSV_FIELDS, main, zoo_entry
from sb3_diffrep.benchmark.profiles import Label
from sb3_diffrep.benchmark.runner import run_one
from sb3_diffrep.benchmark.spec import RunSpec, run_settings
from tests.helpers import TINY_POLICY_KWARGS, run_folder

EVAL_COLUMNS = ["step", "eval_return_mean", "eval_return_std"]
TINY_DIFFREP = repr(dict(policy_kwargs=TINY_POLICY_KWARGS, batch_size=32, n_noise_levels=100))
TINY_BASELINE = "dict(policy_kwargs=dict(net_arch=[16]), batch_size=32)"
KILL_WAIT_S = 600  # the child imports torch and MuJoCo and trains 200 steps: minutes on a loaded 2-core machine


def evaluations(out: Path, label: str, seed: int = 0, env_id: str = "Pendulum-v1") -> list[tuple[float, ...]]:
    """The (step, mean, std) rows of a run's CSV."""
    table = np.genfromtxt(run_folder(out / "runs", label, env_id) / f"seed{seed}.csv", delimiter=",", names=True, ndmin=1)
    return [tuple(float(row[column]) for column in EVAL_COLUMNS) for row in table]


def make_spec(label: Label, out: Path, env_id: str = "Pendulum-v1", seed: int = 0, steps: int = 200, **kwargs) -> RunSpec:
    """A run spec with its settings prepared as the command line prepares them (evaluation every 100 steps, 2 episodes)."""
    evaluation = dict(eval_freq=100, eval_episodes=2, checkpoint_root=out / "checkpoints") | kwargs
    return RunSpec(label.algo, label, env_id, seed, steps, settings=run_settings(label, env_id, steps), out=out, **evaluation)


def arguments(out: Path, steps: int, checkpoint_freq: int, *extra: str) -> list[str]:
    args = ["--envs", "Pendulum-v1", "--steps", str(steps), "--seeds", "1", "--eval-freq", "100", "--eval-episodes", "2"]
    return [*args, "--checkpoint-freq", str(checkpoint_freq), "--threads", "1", "--out", str(out), *extra]


def test_run_killed_by_sigkill_resumes_with_the_same_evaluations(tmp_path):
    labels = ["--algos", "diffrep_sac", "--diffrep-kwargs", TINY_DIFFREP]
    main(arguments(tmp_path / "uninterrupted", 600, 0, *labels))  # no checkpoints at all
    out = tmp_path / "killed"
    command = [sys.executable, "-m", "sb3_diffrep.benchmark", *arguments(out, 600, 100, *labels)]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    checkpoint = run_folder(tmp_path / "uninterrupted" / "runs", "diffrep_sac").name + "/seed0/step_200.ckpt"
    checkpoint = out / "checkpoints" / "Pendulum-v1" / checkpoint  # the same settings: the same folder name
    deadline = time.monotonic() + KILL_WAIT_S
    while not checkpoint.exists() and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    if not checkpoint.exists():
        code = process.poll()
        process.kill()
        pytest.fail(f"no checkpoint {checkpoint.name} within {KILL_WAIT_S} s (exit code {code}; None: still running)")
    os.kill(process.pid, signal.SIGKILL)  # mid-training, between the checkpoints at 200 and 300 (or later)
    process.wait()
    assert process.returncode == -signal.SIGKILL and checkpoint.parent.is_dir()
    assert not (run_folder(out / "runs", "diffrep_sac") / "seed0.done").exists()
    main(arguments(out, 600, 100, *labels))  # the same command again
    assert evaluations(out, "diffrep_sac") == evaluations(tmp_path / "uninterrupted", "diffrep_sac")
    assert [row[0] for row in evaluations(out, "diffrep_sac")] == [100, 200, 300, 400, 500, 600]
    info = json.loads((run_folder(out / "runs", "diffrep_sac") / "seed0.json").read_text())
    assert info["finished"] and [session["from_step"] for session in info["sessions"]][:1] == [0]
    assert len(info["sessions"]) == 2 and info["sessions"][1]["from_step"] >= 200
    assert not checkpoint.parent.exists()  # a finished run's checkpoints are deleted


class Interrupted(BaseException):
    """Stands for a machine stop right after a checkpoint (a BaseException: nothing catches it)."""


def test_standard_labels_interrupted_after_a_checkpoint_resume_exactly(tmp_path, monkeypatch):
    # SB3 SAC with the run-wide target interval and sb3-contrib CrossQ resume from the project's checkpoints too
    labels = ["--profile", "standard", "--labels", "sac_loop2024", "crossq", "--baseline-kwargs", TINY_BASELINE]
    main(arguments(tmp_path / "uninterrupted", 350, 0, *labels))
    interrupted: set[Path] = set()
    save_checkpoint = resume_module.save_checkpoint

    def save_then_stop(model, path):
        written = save_checkpoint(model, path)
        if model.num_timesteps == 200 and path.parent not in interrupted:
            interrupted.add(path.parent)
            raise Interrupted
        return written

    monkeypatch.setattr(resume_module, "save_checkpoint", save_then_stop)
    out = tmp_path / "interrupted"
    for _ in range(2):  # each call stops in one run: sac_loop2024, then crossq (sac_loop2024 resumes and finishes)
        with pytest.raises(Interrupted):
            main(arguments(out, 350, 100, *labels))
    main(arguments(out, 350, 100, *labels, "--jobs", "2"))  # crossq resumes in a worker process
    assert len(interrupted) == 2
    for label in ("sac_loop2024", "crossq"):
        assert evaluations(out, label) == evaluations(tmp_path / "uninterrupted", label)
        assert [row[0] for row in evaluations(out, label)] == [100, 200, 300, 350]


def normalized_pendulum_entry(env_id):
    """The zoo's SAC Pendulum entry with VecNormalize (observations and rewards)."""
    return {**zoo_entry("sac", env_id), "normalize": True}


def reference_and_resumed_rows(
    label: Label, run: dict, tmp_path: Path, monkeypatch, checkpoint_freq: int, lose_json: bool = False
) -> list[RunSpec]:
    """
    Run ``label`` uninterrupted, then again stopped right after its first checkpoint and resumed (its unfinished
    ``seed0.json`` deleted in between with ``lose_json``, as between sittings).

    :return: The two runs' specs, uninterrupted and resumed
    """
    reference, resumed = make_spec(label, tmp_path / "ref", **run), make_spec(label, tmp_path / "resumed", **run)
    resumed = dataclasses.replace(resumed, checkpoint_freq=checkpoint_freq)
    run_one(reference)
    save_checkpoint = resume_module.save_checkpoint

    def save_then_stop(model, path):
        save_checkpoint(model, path)
        raise Interrupted

    monkeypatch.setattr(resume_module, "save_checkpoint", save_then_stop)
    with pytest.raises(Interrupted):
        run_one(resumed)
    monkeypatch.undo()
    if lose_json:
        resumed.csv_path.with_suffix(".json").unlink()
    run_one(resumed)
    assert reference.csv_path.parent.name == resumed.csv_path.parent.name  # the same settings: the same folder name
    return [reference, resumed]


def rows(spec: RunSpec) -> list:
    """The (step, mean, std) rows of a run's CSV."""
    return np.genfromtxt(spec.csv_path, delimiter=",", names=True)[EVAL_COLUMNS].tolist()


def test_normalized_run_interrupted_after_a_checkpoint_resumes_exactly(tmp_path, monkeypatch):
    # the VecNormalize statistics of both envs travel with the checkpoint
    label = Label("sac", entry=normalized_pendulum_entry, overrides=dict(policy_kwargs=dict(net_arch=[16]), batch_size=32))
    run = dict(env_id="Pendulum-v1", seed=0, steps=300, eval_freq=100, eval_episodes=2)
    # The unfinished run's JSON lost between sittings (it is not committed): the checkpoint still names the session.
    reference, resumed = reference_and_resumed_rows(label, run, tmp_path, monkeypatch, checkpoint_freq=200, lose_json=True)
    sessions = json.loads(resumed.csv_path.with_suffix(".json").read_text())["sessions"]
    assert [session["from_step"] for session in sessions] == [0, 200]
    assert rows(reference) == rows(resumed) and len(rows(reference)) == 3


def test_parallel_jobs_give_the_sequential_results(tmp_path):
    args = ["--algos", "sac", "--baseline-kwargs", TINY_BASELINE, "--seeds", "2"]
    main([*arguments(tmp_path / "sequential", 200, 0), *args])
    main([*arguments(tmp_path / "parallel", 200, 0), *args, "--jobs", "2"])
    for seed in (0, 1):
        assert evaluations(tmp_path / "parallel", "sac", seed) == evaluations(tmp_path / "sequential", "sac", seed)


def test_a_run_finished_by_another_process_meanwhile_is_left_as_it_is(tmp_path):
    """Two commands on one folder: a run listed as to do but finished by the other before the lock is not rerun."""
    from sb3_diffrep.benchmark.runner import RunFinishedError
    from sb3_diffrep.benchmark.executors import InProcessExecutor

    task = make_spec(Label("sac", overrides=dict(policy_kwargs=dict(net_arch=[16]), batch_size=32)), tmp_path)
    assert not task.done
    task.csv_path.parent.mkdir(parents=True)
    task.csv_path.write_text("the other process's results\n")
    task.csv_path.with_suffix(".done").touch()  # finished after this command listed it
    with pytest.raises(RunFinishedError, match="finished by another process"):
        run_one(task)
    assert [status for _, (status, _) in InProcessExecutor().map([task])] == ["finished"]
    assert task.csv_path.read_text() == "the other process's results\n"


def test_a_label_whose_settings_change_files_its_new_runs_apart(tmp_path):
    """Runs are keyed by their settings: other settings under the same label never count as, or resume, its runs."""
    main([*arguments(tmp_path, 200, 100), "--algos", "sac", "--baseline-kwargs", TINY_BASELINE])
    [first] = (tmp_path / "runs" / "Pendulum-v1").iterdir()
    before = {path.name: path.read_bytes() for path in first.iterdir()}
    wider = "dict(policy_kwargs=dict(net_arch=[16]), batch_size=64)"
    main([*arguments(tmp_path, 200, 100), "--algos", "sac", "--baseline-kwargs", wider])
    main([*arguments(tmp_path, 300, 100), "--algos", "sac", "--baseline-kwargs", TINY_BASELINE])  # another budget
    folders = sorted(path.name for path in (tmp_path / "runs" / "Pendulum-v1").iterdir())
    assert len(folders) == 3 and all(re.fullmatch(r"sac@[0-9a-f]{8}", name) for name in folders)
    assert {path.name: path.read_bytes() for path in first.iterdir()} == before
    records = [json.loads((tmp_path / "runs" / "Pendulum-v1" / name / "seed0.json").read_text()) for name in folders]
    assert sorted(record["settings"]["batch_size"] + "/" + str(record["steps"]) for record in records) == [
        "32/200",
        "32/300",
        "64/200",
    ]
    summary = (tmp_path / "summary.md").read_text()
    assert all(f"| {name} | 1 |" in summary for name in folders) and "| sac | 1 |" not in summary
    longest = next(name for name, record in zip(folders, records, strict=True) if record["steps"] == 300)
    assert f"compare with `{longest}`, the `sac` runs with most seeds" in summary  # then the most evaluations
    [row] = [line.strip("| ").split(" | ") for line in summary.splitlines() if line.startswith(f"| {longest} | 1 |")]
    assert row[2] == "300" and row[-1] == "1.00"  # × SAC: the reference against itself (others may round to 1.00 too)
    main([*arguments(tmp_path, 200, 100), "--algos", "sac", "--baseline-kwargs", TINY_BASELINE])  # nothing to run
    assert {path.name: path.read_bytes() for path in first.iterdir()} == before


def test_the_digest_is_that_of_the_recorded_identity(tmp_path):
    from sb3_diffrep.benchmark.spec import IDENTITY_KEYS, run_digest

    spec = make_spec(Label("sac", overrides=dict(policy_kwargs=dict(net_arch=[16]), batch_size=32)), tmp_path)
    run_one(spec)
    record = json.loads(spec.csv_path.with_suffix(".json").read_text())
    assert spec.csv_path.parent.name == f"sac@{run_digest(record)}" and set(IDENTITY_KEYS) <= set(record)
    for key in IDENTITY_KEYS:  # each part of the identity changes the digest
        changed = {**record, key: {"other": "1"} if key == "settings" else "other"}
        assert run_digest(changed) != run_digest(record)
    assert run_digest({**record, "seed": 5, "sessions": [], "label_description": "x"}) == run_digest(record)
    machine = record["sessions"][0]["machine"]  # the hardware is recorded per session, not part of the identity
    assert machine["cpu_capability"] == torch.backends.cpu.get_cpu_capability() and machine["cores"] == os.cpu_count()


def test_records_reader_names_the_file_and_orders_seeds(tmp_path):
    from sb3_diffrep.benchmark.records import load_results, read_record

    folder = tmp_path / "runs" / "Pendulum-v1" / "sac@0123abcd"
    folder.mkdir(parents=True)
    for seed, finished in [(10, True), (2, True), (0, False), (1, True)]:
        (folder / f"seed{seed}.csv").write_text(f"{','.join(CSV_FIELDS)}\n100,{seed}.5,0,1,2,3,\n")
        if finished:
            (folder / f"seed{seed}.done").touch()
    table = load_results(tmp_path)
    assert table["seed"].tolist() == [1, 2, 10] and table["eval_return_mean"].tolist() == [1.5, 2.5, 10.5]
    assert set(table["label"]) == {"sac"} and set(table["digest"]) == {"0123abcd"} and table["eval_success_rate"].isna().all()
    for text, problem in [("[1, 2]", "a JSON list, not an object"), ('{"seed": 3', "Expecting")]:
        (folder / "seed3.json").write_text(text)
        with pytest.raises(ValueError, match=rf"sac@0123abcd/seed3\.json: unreadable \({problem}"):
            read_record(folder / "seed3.json")


def test_a_run_whose_settings_differ_from_its_spec_refuses_to_write(tmp_path):
    spec = make_spec(Label("sac", overrides=dict(policy_kwargs=dict(net_arch=[16]), batch_size=32)), tmp_path)
    tampered = dataclasses.replace(spec, settings={**spec.settings, "batch_size": "64"})
    with pytest.raises(RuntimeError, match="its settings here differ from its spec's"):
        run_one(tampered)
    assert not tampered.csv_path.parent.exists()


def test_migration_moves_old_layout_runs_to_their_digest_folder_with_the_same_summary(tmp_path):
    sys.path.insert(0, str(Path(__file__).parents[1] / "scripts"))
    try:
        import migrate_results_layout
    finally:
        sys.path.pop(0)
    kwargs = "dict(policy_kwargs=dict(net_arch=[16]), batch_size=32)"
    main([*arguments(tmp_path, 200, 0), "--algos", "sac", "--baseline-kwargs", kwargs, "--seeds", "2"])
    main(
        [
            *arguments(tmp_path, 200, 0),
            "--algos",
            "diffrep_sac",
            "--diffrep-kwargs",
            TINY_DIFFREP[:-1] + ", 'representation_updates': 2}",
        ]
    )
    summary = (tmp_path / "summary.md").read_text()
    new_layout = {path.relative_to(tmp_path): path.read_bytes() for path in (tmp_path / "runs").rglob("seed*")}
    for folder in list((tmp_path / "runs" / "Pendulum-v1").iterdir()):  # back to 0.2's layout and setting names
        old = folder.with_name(folder.name.split("@")[0])
        folder.rename(old)
        for path in old.glob("seed*.json"):
            record = json.loads(path.read_text())
            if "representation_updates" in record["settings"]:
                record["settings"]["feature_updates"] = record["settings"].pop("representation_updates")
            path.write_text(json.dumps(record))
    sac_folder = next(path for path in new_layout if path.parent.name.startswith("sac@")).parent
    (tmp_path / sac_folder / "seed1.csv").parent.mkdir(parents=True)
    (tmp_path / sac_folder / "seed1.csv").write_text("taken")  # a target that exists: nothing of the folder moves
    with pytest.raises(ValueError, match=r"seed1\.csv exist\(s\); nothing of .*sac moved"):
        migrate_results_layout.main([str(tmp_path)])
    assert sorted(path.name for path in (tmp_path / "runs" / "Pendulum-v1" / "sac").iterdir())[:2] == [
        "seed0.csv",
        "seed0.done",
    ]
    (tmp_path / sac_folder / "seed1.csv").unlink()
    (tmp_path / sac_folder).rmdir()
    old_checkpoint = tmp_path / "ckpt" / "Pendulum-v1" / "sac" / "seed1"  # an unfinished run's checkpoint moves too
    old_checkpoint.mkdir(parents=True)
    (old_checkpoint / "step_100.ckpt").write_text("checkpoint")
    migrate_results_layout.main([str(tmp_path), "--checkpoint-dir", str(tmp_path / "ckpt")])
    assert (tmp_path / "ckpt" / sac_folder.relative_to("runs") / "seed1" / "step_100.ckpt").read_text() == "checkpoint"
    assert not (tmp_path / "ckpt" / "Pendulum-v1" / "sac").exists()
    migrated = {path.relative_to(tmp_path): path.read_bytes() for path in (tmp_path / "runs").rglob("seed*")}
    assert migrated.keys() == new_layout.keys()
    assert all(migrated[path] == new_layout[path] for path in migrated if path.suffix != ".json")
    main(["--summarize", "--out", str(tmp_path)])
    assert (tmp_path / "summary.md").read_text() == summary
    migrate_results_layout.main([str(tmp_path)])  # nothing left to move
    assert {path.relative_to(tmp_path) for path in (tmp_path / "runs").rglob("seed*")} == migrated.keys()


def test_recurrent_ppo_run_interrupted_after_a_checkpoint_resumes_exactly(tmp_path, monkeypatch):
    # the POMDP profile's on-policy baseline: LSTM states, VecNormalize statistics and the rollout position travel with
    # the checkpoint (taken between two rollouts); nothing is evaluated past the run's length
    from sb3_diffrep.benchmark.profiles import PROFILES

    tiny = dict(n_steps=64, batch_size=32, n_epochs=2, policy_kwargs=dict(lstm_hidden_size=8))
    label = dataclasses.replace(PROFILES["pomdp"].labels["ppo_lstm"], overrides=tiny)
    run = dict(env_id="Hopper-MaskedVel-v5", seed=0, steps=300, eval_freq=100, eval_episodes=1)
    reference, resumed = reference_and_resumed_rows(label, run, tmp_path, monkeypatch, checkpoint_freq=128)
    assert rows(reference) == rows(resumed)
    assert [row[0] for row in rows(reference)] == [100, 200, 300]  # the last rollout runs to step 320: none there
    settings = json.loads(reference.csv_path.with_suffix(".json").read_text())["settings"]
    assert settings["frame_stack"] == "None" and settings["policy"] == "MlpLstmPolicy"


CALLBACKS = "stable_baselines3.common.callbacks"


def _sac_entry_with(**keys):
    """A label's entry function: rl_zoo3's SAC entry with ``keys`` over it (wrappers, callbacks)."""
    return lambda env_id: {**zoo_entry("sac", env_id), **keys}


def test_the_digest_covers_wrappers_and_callbacks_and_not_the_order_of_keys(tmp_path):
    """Every setting that changes a run is in its digest (the entry's wrappers and callbacks); key order is not."""
    from torch import nn

    def folder(label: Label) -> str:
        return make_spec(label, tmp_path).folder_name

    plain = folder(Label("sac"))
    one_order = folder(Label("sac", overrides=dict(policy_kwargs=dict(net_arch=[16], activation_fn=nn.ReLU))))
    other_order = folder(Label("sac", overrides=dict(policy_kwargs=dict(activation_fn=nn.ReLU, net_arch=[16]))))
    assert one_order == other_order != plain
    nested = [{"gymnasium.wrappers.TimeAwareObservation": {"flatten": True, "normalize_time": False}}]
    reordered = [{"gymnasium.wrappers.TimeAwareObservation": {"normalize_time": False, "flatten": True}}]
    assert folder(Label("sac", task={"env_wrapper": nested})) == folder(Label("sac", task={"env_wrapper": reordered}))
    changed = {
        "env_wrapper": Label("sac", task={"env_wrapper": "gymnasium.wrappers.ClipAction"}),
        "env_wrapper kwargs": Label("sac", task={"env_wrapper": [{"gymnasium.wrappers.TimeAwareObservation": {}}]}),
        "vec_env_wrapper": Label("sac", entry=_sac_entry_with(vec_env_wrapper="stable_baselines3.common.vec_env.VecCheckNan")),
        "callback": Label(
            "sac",
            entry=_sac_entry_with(
                callback=[{"stable_baselines3.common.callbacks.StopTrainingOnMaxEpisodes": {"max_episodes": 5}}]
            ),
        ),
    }
    folders = {name: folder(label) for name, label in changed.items()}
    assert len({plain, *folders.values()}) == 1 + len(changed), folders
    settings = make_spec(changed["vec_env_wrapper"], tmp_path).settings
    assert settings["vec_env_wrapper"] == "stable_baselines3.common.vec_env.VecCheckNan"


def test_a_run_stopped_by_a_callback_is_not_finished(tmp_path):
    """A callback that ends training early gives an unfinished run: not ``.done``, reported, not run again."""
    from sb3_diffrep.benchmark.executors import run_all
    from sb3_diffrep.benchmark.summary import summarize

    stopper = [{f"{CALLBACKS}.StopTrainingOnMaxEpisodes": {"max_episodes": 1}}]
    label = Label("sac", entry=_sac_entry_with(callback=stopper), overrides=dict(policy_kwargs=dict(net_arch=[16])))
    stopped, finished = make_spec(label, tmp_path, steps=400), make_spec(label, tmp_path, seed=1, steps=400)
    finished = dataclasses.replace(finished, label=Label("sac", overrides=dict(policy_kwargs=dict(net_arch=[16]))))
    finished = dataclasses.replace(finished, settings=run_settings(finished.label, "Pendulum-v1", 400))
    assert run_one(stopped) == 200  # Pendulum's episodes are 200 steps long
    assert not stopped.done and stopped.stopped
    record = json.loads(stopped.csv_path.with_suffix(".json").read_text())
    assert record["finished"] is False and record["stopped_early_at"] == 200
    assert [row[0] for row in evaluations(tmp_path, "sac")] == [100, 200]
    problems = run_all([stopped, finished])  # the stopped run is not run again; the other runs
    assert finished.done and problems == [f"{stopped}: stopped early before (seed<k>.stopped), not run again"]
    summary = summarize(tmp_path, ["Pendulum-v1"], ["sac"], 200)
    assert f"- `{stopped.folder_name}` seed 0: env step 200 of 400" in summary
    assert "| sac | 1 | 400 |" in summary  # the finished seed alone (the only folder with one), at its budget


def test_a_wrapper_that_ends_episodes_above_the_monitor_is_refused_instead_of_hanging(tmp_path):
    """A task ``env_wrapper`` that ends episodes sits above the Monitor: the run raises at once, it never hangs."""

    def timeout(*_):
        raise TimeoutError("the run hangs")

    label = Label("sac", task={"env_wrapper": [{"gymnasium.wrappers.TimeLimit": {"max_episode_steps": 50}}]})
    spec = make_spec(dataclasses.replace(label, overrides=dict(policy_kwargs=dict(net_arch=[16]))), tmp_path, steps=200)
    previous = signal.signal(signal.SIGALRM, timeout)
    signal.alarm(120)
    try:
        with pytest.raises(ValueError, match=r"env_wrapper .*TimeLimit.* ended an episode that the Monitor below it"):
            run_one(spec)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    assert not spec.done


def test_the_benchmark_builds_entries_with_the_zoo_entry_points_fixes(tmp_path):
    """One ExperimentManager for the zoo and the benchmark: ParallelTrainCallback for any algorithm, eval env kwargs."""
    import sb3_diffrep.zoo
    from sb3_diffrep.benchmark.config import ZooEntry

    entry = {**zoo_entry("sac", "Pendulum-v1"), "callback": "rl_zoo3.callbacks.ParallelTrainCallback"}
    entry["env_kwargs"] = {"g": 9.0}
    zoo = ZooEntry("sac", "Pendulum-v1", entry, n_timesteps=100)
    assert isinstance(zoo, sb3_diffrep.zoo.DiffRepExperimentManager)
    assert [type(callback) for callback in zoo.callbacks] == [sb3_diffrep.zoo.ParallelTrainCallback]
    assert zoo.eval_env_kwargs == {"g": 9.0}
    assert zoo.make_env(0, eval_env=True).get_attr("g") == [9.0]


def test_migration_files_runs_of_older_digests_under_todays(tmp_path):
    """A run filed under the digest of older code (nested settings in insertion order) moves to today's folder."""
    sys.path.insert(0, str(Path(__file__).parents[1] / "scripts"))
    try:
        import migrate_results_layout
    finally:
        sys.path.pop(0)
    from torch import nn

    spec = make_spec(Label("sac", overrides=dict(policy_kwargs=dict(net_arch=[16], activation_fn=nn.Tanh))), tmp_path)
    run_one(spec)
    today = {path.name: path.read_bytes() for path in spec.csv_path.parent.iterdir()}
    record = json.loads(spec.csv_path.with_suffix(".json").read_text())
    assert (
        record["settings"]["policy_kwargs"]
        == "{'activation_fn': <class 'torch.nn.modules.activation.Tanh'>, 'net_arch': [16]}"
    )
    old = spec.csv_path.parent.with_name("sac@0badcafe")  # as 0.2 wrote it: the dict in the order it was given
    spec.csv_path.parent.rename(old)
    record["settings"]["policy_kwargs"] = "{'net_arch': [16], 'activation_fn': <class 'torch.nn.modules.activation.Tanh'>}"
    (old / "seed0.json").write_text(json.dumps(record))
    migrate_results_layout.main([str(tmp_path)])
    assert (
        not old.exists() and {path.name: path.read_bytes() for path in spec.csv_path.parent.iterdir()}.keys() == today.keys()
    )
    moved = {path.name: path.read_bytes() for path in spec.csv_path.parent.iterdir()}
    assert moved["seed0.csv"] == today["seed0.csv"]
    assert json.loads(moved["seed0.json"]) == json.loads(today["seed0.json"])
    migrate_results_layout.main([str(tmp_path)])  # nothing left to move
    assert {path.name: path.read_bytes() for path in spec.csv_path.parent.iterdir()} == moved


def test_a_run_closes_its_envs_however_it_ends(tmp_path, monkeypatch):
    from sb3_diffrep.benchmark.spec import PreparedRun

    made, closed, close, prepare = [], [], PreparedRun.close, resume_module.prepare_run
    monkeypatch.setattr(PreparedRun, "close", lambda self: (closed.append(self), close(self)))
    monkeypatch.setattr(resume_module, "prepare_run", lambda *args: made.append(prepare(*args)) or made[-1])
    label = Label("sac", overrides=dict(policy_kwargs=dict(net_arch=[16]), batch_size=32))
    run_one(make_spec(label, tmp_path, steps=100))  # finished: one command runs many runs in one process
    assert made and all(any(run is other for other in closed) for run in made)

    def unreadable(folder):
        raise OSError(f"{folder}: disk error")

    monkeypatch.setattr(resume_module, "latest_run_checkpoint", unreadable)  # a run that fails once its envs exist
    with pytest.raises(OSError, match="disk error"):
        run_one(make_spec(label, tmp_path / "b"))
    assert len(made) == 2 and any(run is made[1] for run in closed)
