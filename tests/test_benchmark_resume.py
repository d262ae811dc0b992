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

import sb3_diffrep.benchmark.resume as resume_module
from sb3_diffrep.benchmark import main, zoo_entry
from sb3_diffrep.benchmark.profiles import Label
from sb3_diffrep.benchmark.runner import run_one
from tests.helpers import TINY_POLICY_KWARGS

EVAL_COLUMNS = ["step", "eval_return_mean", "eval_return_std"]
TINY_DIFFREP = repr(dict(policy_kwargs=TINY_POLICY_KWARGS, batch_size=32, n_noise_levels=100))
TINY_BASELINE = "dict(policy_kwargs=dict(net_arch=[16]), batch_size=32)"


def evaluations(out: Path, label: str, seed: int = 0, env_id: str = "Pendulum-v1") -> list[tuple[float, ...]]:
    """The (step, mean, std) rows of a run's CSV."""
    table = np.genfromtxt(out / "runs" / env_id / label / f"seed{seed}.csv", delimiter=",", names=True, ndmin=1)
    return [tuple(float(row[column]) for column in EVAL_COLUMNS) for row in table]


def arguments(out: Path, steps: int, checkpoint_freq: int, *extra: str) -> list[str]:
    args = ["--envs", "Pendulum-v1", "--steps", str(steps), "--seeds", "1", "--eval-freq", "100", "--eval-episodes", "2"]
    return [*args, "--checkpoint-freq", str(checkpoint_freq), "--threads", "1", "--out", str(out), *extra]


def test_run_killed_by_sigkill_resumes_with_the_same_evaluations(tmp_path):
    labels = ["--algos", "diffrep_sac", "--diffrep-kwargs", TINY_DIFFREP]
    main(arguments(tmp_path / "uninterrupted", 600, 0, *labels))  # no checkpoints at all
    out = tmp_path / "killed"
    command = [sys.executable, "-m", "sb3_diffrep.benchmark", *arguments(out, 600, 100, *labels)]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    checkpoint = out / "checkpoints" / "Pendulum-v1" / "diffrep_sac" / "seed0" / "step_200.ckpt"
    deadline = time.monotonic() + 120
    while not checkpoint.exists() and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    os.kill(process.pid, signal.SIGKILL)  # mid-training, between the checkpoints at 200 and 300 (or later)
    process.wait()
    assert process.returncode == -signal.SIGKILL and checkpoint.parent.is_dir()
    assert not (out / "runs" / "Pendulum-v1" / "diffrep_sac" / "seed0.done").exists()
    main(arguments(out, 600, 100, *labels))  # the same command again
    assert evaluations(out, "diffrep_sac") == evaluations(tmp_path / "uninterrupted", "diffrep_sac")
    assert [row[0] for row in evaluations(out, "diffrep_sac")] == [100, 200, 300, 400, 500, 600]
    info = json.loads((out / "runs" / "Pendulum-v1" / "diffrep_sac" / "seed0.json").read_text())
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
) -> list[list]:
    """
    Run ``label`` uninterrupted, then again stopped right after its first checkpoint and resumed (its unfinished
    ``seed0.json`` deleted in between with ``lose_json``, as between sittings).

    :return: The (step, mean, std) rows of the two CSVs
    """
    run_one(label, **run, csv_path=tmp_path / "ref" / "seed0.csv")
    save_checkpoint = resume_module.save_checkpoint

    def save_then_stop(model, path):
        save_checkpoint(model, path)
        raise Interrupted

    monkeypatch.setattr(resume_module, "save_checkpoint", save_then_stop)
    resumed = dict(csv_path=tmp_path / "resumed" / "seed0.csv", checkpoint_dir=tmp_path / "ckpt")
    with pytest.raises(Interrupted):
        run_one(label, **run, **resumed, checkpoint_freq=checkpoint_freq)
    monkeypatch.undo()
    if lose_json:
        (tmp_path / "resumed" / "seed0.json").unlink()
    run_one(label, **run, **resumed, checkpoint_freq=checkpoint_freq)
    return [
        np.genfromtxt(tmp_path / name / "seed0.csv", delimiter=",", names=True)[EVAL_COLUMNS].tolist()
        for name in ("ref", "resumed")
    ]


def test_normalized_run_interrupted_after_a_checkpoint_resumes_exactly(tmp_path, monkeypatch):
    # the VecNormalize statistics of both envs travel with the checkpoint
    label = Label("sac", entry=normalized_pendulum_entry, overrides=dict(policy_kwargs=dict(net_arch=[16]), batch_size=32))
    run = dict(env_id="Pendulum-v1", seed=0, steps=300, eval_freq=100, eval_episodes=2)
    # The unfinished run's JSON lost between sittings (it is not committed): the checkpoint still names the session.
    rows = reference_and_resumed_rows(label, run, tmp_path, monkeypatch, checkpoint_freq=200, lose_json=True)
    sessions = json.loads((tmp_path / "resumed" / "seed0.json").read_text())["sessions"]
    assert [session["from_step"] for session in sessions] == [0, 200]
    assert rows[0] == rows[1] and len(rows[0]) == 3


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
    from sb3_diffrep.benchmark.scheduler import RunTask

    label = Label("sac", overrides=dict(policy_kwargs=dict(net_arch=[16]), batch_size=32))
    task = RunTask("sac", label, "Pendulum-v1", 0, 200, 100, 2, tmp_path, tmp_path / "checkpoints", 0)
    assert not task.done
    task.csv_path.parent.mkdir(parents=True)
    task.csv_path.write_text("the other process's results\n")
    task.csv_path.with_suffix(".done").touch()  # finished after this command listed it
    with pytest.raises(RunFinishedError, match="finished by another process"):
        task.run()
    assert [status for _, (status, _) in InProcessExecutor().map([task])] == ["finished"]
    assert task.csv_path.read_text() == "the other process's results\n"


def test_runs_on_record_with_other_settings_are_refused(tmp_path):
    """A label whose settings changed since its runs: neither counted as the new settings' runs nor resumed."""
    main([*arguments(tmp_path, 200, 100), "--algos", "sac", "--baseline-kwargs", TINY_BASELINE])
    wider = "dict(policy_kwargs=dict(net_arch=[16]), batch_size=64)"
    with pytest.raises(SystemExit, match=r"runs/Pendulum-v1/sac/seed0: batch_size '32' recorded, '64' now"):
        main([*arguments(tmp_path, 200, 100), "--algos", "sac", "--baseline-kwargs", wider])
    with pytest.raises(SystemExit, match=r"steps '200' recorded, '300' now"):
        main([*arguments(tmp_path, 300, 100), "--algos", "sac", "--baseline-kwargs", TINY_BASELINE])
    before = evaluations(tmp_path, "sac")
    (tmp_path / "runs" / "Pendulum-v1" / "sac" / "seed0.done").unlink()  # unfinished: its JSON is on record too
    with pytest.raises(SystemExit, match="other settings than their label's now"):
        main([*arguments(tmp_path, 200, 100), "--algos", "sac", "--baseline-kwargs", wider])
    assert evaluations(tmp_path, "sac") == before
    main([*arguments(tmp_path, 200, 100), "--algos", "sac", "--baseline-kwargs", TINY_BASELINE])  # same settings: runs
    assert (tmp_path / "runs" / "Pendulum-v1" / "sac" / "seed0.done").exists()


def test_unreadable_or_settingless_json_on_record_is_refused(tmp_path):
    from sb3_diffrep.benchmark.runner import RecordedSettingsError
    from sb3_diffrep.benchmark.scheduler import RunTask, check_recorded_settings

    task = RunTask("sac", Label("sac"), "Pendulum-v1", 0, 200, 100, 2, tmp_path, tmp_path / "checkpoints", 0)
    check_recorded_settings([task])  # nothing on record: nothing to refuse
    json_path = task.csv_path.with_suffix(".json")
    json_path.parent.mkdir(parents=True)
    for text, problem in [('{"label": "sac", "sett', "unreadable"), ('{"label": "sac", "steps": 200}', "not recorded")]:
        json_path.write_text(text)
        assert task.recorded_differences() == {"settings": (problem, "the label's")}
        with pytest.raises(RecordedSettingsError, match=f"sac/seed0: settings '{problem}' recorded"):
            check_recorded_settings([task])


def test_run_info_reader_names_the_file_and_orders_seeds(tmp_path):
    from sb3_diffrep.benchmark.runinfo import RunInfoError, finished_run_infos, read_run_info, recorded_settings

    folder = tmp_path / "runs" / "Pendulum-v1" / "sac"
    folder.mkdir(parents=True)
    for seed, finished in [(10, True), (2, True), (0, False), (1, True)]:
        info = {"seed": seed, "steps": 200, "settings": {"batch_size": "32"}, "finished": finished}
        (folder / f"seed{seed}.json").write_text(json.dumps(info))
    (folder / "seed3.json.partial").write_text("{")  # a write in progress is not a run's JSON
    assert [info["seed"] for info in finished_run_infos(folder)] == [1, 2, 10]
    assert recorded_settings(read_run_info(folder / "seed2.json")) == {"batch_size": "32", "steps": "200"}
    with pytest.raises(RunInfoError, match=r"seed2\.json: records no settings"):
        recorded_settings({"steps": 200}, folder / "seed2.json")
    for text, problem in [("[1, 2]", "a JSON list, not an object"), ('{"seed": 3', "Expecting")]:
        (folder / "seed3.json").write_text(text)
        with pytest.raises(RunInfoError, match=rf"sac/seed3\.json: unreadable \({problem}"):
            read_run_info(folder / "seed3.json")
        with pytest.raises(RunInfoError, match=r"seed3\.json"):
            finished_run_infos(folder)


def test_relabel_moves_runs_and_an_unfinished_run_resumes_under_the_new_label(tmp_path, monkeypatch, capsys):
    from sb3_diffrep.benchmark.runner import run_lock

    tiny = ["--algos", "sac", "--baseline-kwargs", TINY_BASELINE, "--seeds", "2"]
    main([*arguments(tmp_path / "ref", 300, 0), *tiny])
    save_checkpoint = resume_module.save_checkpoint

    def save_then_stop(model, path):
        written = save_checkpoint(model, path)
        if path.parent.name == "seed1" and model.num_timesteps == 200:
            raise Interrupted
        return written

    monkeypatch.setattr(resume_module, "save_checkpoint", save_then_stop)
    out = tmp_path / "out"
    with pytest.raises(Interrupted):  # seed 0 finishes, seed 1 stops after its checkpoint at 200
        main([*arguments(out, 300, 100), *tiny])
    monkeypatch.undo()
    runs, checkpoints = out / "runs" / "Pendulum-v1", out / "checkpoints" / "Pendulum-v1"
    before = sorted(str(path.relative_to(out)) for path in out.rglob("seed*") if ".lock" not in path.name)
    relabel = ["--out", str(out), "--envs", "Pendulum-v1", "--relabel", "sac", "sac_tiny"]
    for arguments_, error in [
        (relabel, "--why: say why"),
        ([*relabel, "--why", "x", "--seeds", "1"], "--seeds do not apply"),
        (["--out", str(out), "--relabel", "sac", "sac_tiny", "--why", "tiny"], "give them"),
    ]:
        with pytest.raises(SystemExit) as raised:
            main(arguments_)
        assert error in str(raised.value) + capsys.readouterr().err
    for lock in (checkpoints / "sac" / "seed1.lock", checkpoints / "sac_tiny" / "seed0.lock"):  # a run of either label
        with run_lock(lock), pytest.raises(SystemExit, match="another process; nothing moved"):
            main([*relabel, "--why", "tiny networks"])
    (checkpoints / "sac_tiny" / "seed0").mkdir(parents=True)  # the new label has a checkpoint of seed 0
    with pytest.raises(SystemExit, match=r"already has runs of the same seeds; nothing moved: .*sac_tiny/seed0$"):
        main([*relabel, "--why", "tiny networks"])
    (checkpoints / "sac_tiny" / "seed0").rmdir()
    (runs / "sac" / "seed1.json").write_text("{")
    with pytest.raises(SystemExit, match=r"sac/seed1\.json: unreadable .*; nothing moved"):
        main([*relabel, "--why", "tiny networks"])
    assert sorted(str(path.relative_to(out)) for path in out.rglob("seed*") if ".lock" not in path.name) == before
    (runs / "sac" / "seed1.json").unlink()  # an unfinished run's JSON may be gone: its checkpoint names its sessions

    main([*relabel, "--why", "tiny networks"])
    assert not (runs / "sac").exists() and not (checkpoints / "sac" / "seed1").exists()
    assert sorted(path.name for path in (runs / "sac_tiny").iterdir()) == [
        "seed0.csv",
        "seed0.done",
        "seed0.json",
        "seed1.csv",
    ]
    assert (checkpoints / "sac_tiny" / "seed1" / "step_200.ckpt").exists()
    info = json.loads((runs / "sac_tiny" / "seed0.json").read_text())
    assert info["label"] == "sac_tiny" and info["relabelled"] == [{"from": "sac", "to": "sac_tiny", "why": "tiny networks"}]
    summary = (out / "summary.md").read_text()
    assert "| sac_tiny |" in summary and "| sac |" not in summary

    # the same settings under the new name: seed 0 counts as finished, seed 1 resumes from its moved checkpoint
    main([*arguments(out, 300, 100), *tiny, "--baseline-suffix", "_tiny"])
    for seed in (0, 1):
        assert evaluations(out, "sac_tiny", seed) == evaluations(tmp_path / "ref", "sac", seed)
    info = json.loads((runs / "sac_tiny" / "seed1.json").read_text())
    assert info["finished"] and [s["from_step"] for s in info["sessions"]] == [0, 200]


def test_a_run_started_on_a_json_with_other_settings_refuses_to_write(tmp_path):
    # run_one checks under its lock too: runs moved into a label's folder after its command checked them
    from sb3_diffrep.benchmark.runner import RecordedSettingsError

    csv_path = tmp_path / "runs" / "Pendulum-v1" / "sac" / "seed0.csv"
    run = dict(env_id="Pendulum-v1", seed=0, steps=200, eval_freq=100, eval_episodes=2, csv_path=csv_path)
    run_one(Label("sac", overrides=dict(policy_kwargs=dict(net_arch=[16]), batch_size=32)), **run)
    csv_path.with_suffix(".done").unlink()
    written = {path.name: path.read_bytes() for path in csv_path.parent.iterdir()}
    with pytest.raises(RecordedSettingsError, match=r"sac/seed0: batch_size '32' recorded, '64' now"):
        run_one(Label("sac", overrides=dict(policy_kwargs=dict(net_arch=[16]), batch_size=64)), **run)
    assert {path.name: path.read_bytes() for path in csv_path.parent.iterdir()} == written


@pytest.mark.parametrize(
    "source, target, problem",
    [
        ("sac", "sac", "the same label"),
        ("sac", "../sac", "not a folder name"),
        ("crossq", "crossq_old", "no runs of 'crossq'"),
    ],
)
def test_relabel_refuses_what_it_cannot_move(tmp_path, source, target, problem):
    from sb3_diffrep.benchmark.relabel import RelabelError, relabel_runs

    (tmp_path / "runs" / "Pendulum-v1" / "sac").mkdir(parents=True)
    (tmp_path / "runs" / "Pendulum-v1" / "sac" / "seed0.csv").write_text("step\n")
    with pytest.raises(RelabelError, match=re.escape(problem)):
        relabel_runs(tmp_path, ["Pendulum-v1"], source, target, "why", tmp_path / "checkpoints")
    assert (tmp_path / "runs" / "Pendulum-v1" / "sac" / "seed0.csv").exists()


def test_recurrent_ppo_run_interrupted_after_a_checkpoint_resumes_exactly(tmp_path, monkeypatch):
    # the POMDP profile's on-policy baseline: LSTM states, VecNormalize statistics and the rollout position travel with
    # the checkpoint (taken between two rollouts); nothing is evaluated past the run's length
    from sb3_diffrep.benchmark.profiles import POMDP_LABELS

    tiny = dict(n_steps=64, batch_size=32, n_epochs=2, policy_kwargs=dict(lstm_hidden_size=8))
    label = dataclasses.replace(POMDP_LABELS["ppo_lstm"], overrides=tiny)
    run = dict(env_id="Hopper-MaskedVel-v5", seed=0, steps=300, eval_freq=100, eval_episodes=1)
    rows = reference_and_resumed_rows(label, run, tmp_path, monkeypatch, checkpoint_freq=128)
    assert rows[0] == rows[1]
    assert [row[0] for row in rows[0]] == [100, 200, 300]  # the last rollout runs to step 320: no evaluation there
    settings = json.loads((tmp_path / "ref" / "seed0.json").read_text())["settings"]
    assert settings["frame_stack"] == "None" and settings["policy"] == "MlpLstmPolicy"
