"""Executors of the benchmark: the process pool and dask.distributed write the same evaluations; a lost worker's run
resumes from its checkpoint."""

import json
import os
import threading
import time

import pytest

from sb3_diffrep.benchmark import main
from sb3_diffrep.benchmark.executors import DaskExecutor, InProcessExecutor, ProcessPoolExecutor
from sb3_diffrep.benchmark.profiles import Label
from sb3_diffrep.benchmark.spec import RunSpec
from tests.helpers import TINY_POLICY_KWARGS
from tests.test_benchmark_resume import TINY_BASELINE, arguments, evaluations, make_spec

distributed = pytest.importorskip("distributed")  # the [cluster] extra; installed with [tests], so CI runs these


def test_dask_and_the_process_pool_write_the_same_evaluations(tmp_path):
    args = ["--algos", "sac", "--baseline-kwargs", TINY_BASELINE, "--seeds", "2", "--jobs", "2"]
    main([*arguments(tmp_path / "pool", 200, 0), *args])
    main([*arguments(tmp_path / "dask", 200, 0), *args, "--executor", "dask"])
    for seed in (0, 1):
        assert evaluations(tmp_path / "dask", "sac", seed) == evaluations(tmp_path / "pool", "sac", seed)
    assert len(evaluations(tmp_path / "dask", "sac", 1)) == 2


def test_scheduler_needs_the_dask_executor(tmp_path):
    with pytest.raises(SystemExit):
        main([*arguments(tmp_path, 200, 0), "--algos", "sac", "--scheduler", "tcp://127.0.0.1:1"])


def _task(out, checkpoint_freq: int) -> RunSpec:
    label = Label("diffrep_sac", overrides=dict(policy_kwargs=TINY_POLICY_KWARGS, batch_size=32, n_noise_levels=100))
    return make_spec(label, out, steps=600, checkpoint_freq=checkpoint_freq)


def test_a_run_lost_with_its_dask_worker_resumes_from_its_checkpoint(tmp_path):
    reference = _task(tmp_path / "reference", 0)
    [(_, outcome)] = list(InProcessExecutor().map([reference]))
    assert outcome[0] == "done"
    task = _task(tmp_path / "killed", 100)
    cluster = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    )
    observer = distributed.Client(cluster)
    try:
        outcomes = []
        runner = threading.Thread(
            target=lambda: outcomes.extend(DaskExecutor(2, 1, cluster.scheduler_address).map([task])), daemon=True
        )
        runner.start()
        checkpoint = task.checkpoint_dir / "step_200.ckpt"
        deadline = time.monotonic() + 180
        while not checkpoint.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert checkpoint.exists(), "the run wrote no checkpoint"
        busy = [address for address, keys in observer.processing().items() if keys]
        assert len(busy) == 1
        pid = observer.run(os.getpid, workers=busy)[busy[0]]
        os.kill(pid, 9)  # the worker dies mid-run (after its checkpoint at 200); the scheduler reschedules the run
        runner.join(timeout=300)
        assert not runner.is_alive()
    finally:
        observer.close()
        cluster.close()
    assert [(t.seed, outcome[0]) for t, outcome in outcomes] == [(0, "done")]
    killed, uninterrupted = evaluations(tmp_path / "killed", "diffrep_sac"), evaluations(tmp_path / "reference", "diffrep_sac")
    assert killed == uninterrupted and [row[0] for row in killed] == [100, 200, 300, 400, 500, 600]
    info = json.loads(task.csv_path.with_suffix(".json").read_text())
    assert info["finished"] and len(info["sessions"]) == 2 and info["sessions"][1]["from_step"] >= 200


def test_the_process_pool_retries_the_runs_of_a_dead_worker(tmp_path, monkeypatch):
    """A worker that dies breaks the standard library's pool: its runs are tried again in a new pool."""
    task = make_spec(Label("sac"), tmp_path)
    monkeypatch.setattr("sb3_diffrep.benchmark.executors.execute", _die_once)
    os.environ["SB3_DIFFREP_TEST_MARKER"] = str(tmp_path / "died")
    try:
        outcomes = list(ProcessPoolExecutor(1, 1, max_retries=1).map([task]))
    finally:
        del os.environ["SB3_DIFFREP_TEST_MARKER"]
    assert [outcome for _, outcome in outcomes] == [("done", 0.0)] and (tmp_path / "died").exists()
    (tmp_path / "died").unlink()
    os.environ["SB3_DIFFREP_TEST_MARKER"] = str(tmp_path / "died")
    try:
        [(_, outcome)] = list(ProcessPoolExecutor(1, 1, max_retries=0).map([task]))  # no retry: reported
    finally:
        del os.environ["SB3_DIFFREP_TEST_MARKER"]
    assert outcome == ("error", "its worker process died (1 tries)")


def _die_once(task, threads, started=None):
    """Kill this worker process the first time (a marker file records it), then report the run done."""
    if started is not None:
        started.touch()
    marker = os.environ["SB3_DIFFREP_TEST_MARKER"]
    if not os.path.exists(marker):
        open(marker, "w").close()
        os._exit(1)
    return "done", 0.0


def test_a_queued_run_lost_with_a_dead_worker_keeps_its_tries(tmp_path, monkeypatch):
    """A run waiting in the pool's call queue (``Future.running()`` already) when a worker dies was not started: it is
    tried again without spending a try; the run that killed its worker spends its own."""
    first, second = make_spec(Label("sac"), tmp_path), make_spec(Label("sac"), tmp_path, seed=1)
    monkeypatch.setattr("sb3_diffrep.benchmark.executors.execute", _die_on_seed_0)
    outcomes = dict((spec.seed, outcome) for spec, outcome in ProcessPoolExecutor(1, 1, max_retries=0).map([first, second]))
    assert outcomes == {0: ("error", "its worker process died (1 tries)"), 1: ("done", 0.0)}


def _die_on_seed_0(task, threads, started=None):
    """Kill this worker process on seed 0 (after a pause, so that seed 1 sits in the pool's call queue meanwhile)."""
    if started is not None:
        started.touch()
    if task.seed == 0:
        time.sleep(1.0)
        os._exit(1)
    return "done", 0.0
