"""
Hyperparameter search on a real PostgreSQL database (``pytest -k postgres``): two zoo workers on one study, one
killed mid-trial with SIGKILL; the study still reaches its trial count, the killed trial is marked failed and tried
again. The server is the Debian ``postgresql`` package's (``.ci/run`` installs it); without it the test fails.
"""

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import optuna
import pytest

from tests.test_zoo import ALGO_NAME, TINY_PARAMS


def _server_binaries() -> Path:
    """The folder of ``initdb`` and ``pg_ctl``: ``$PG_BIN``, else the newest ``/usr/lib/postgresql/*/bin``, else the PATH."""
    candidates = [Path(os.environ["PG_BIN"])] if "PG_BIN" in os.environ else []
    candidates += sorted(Path("/usr/lib/postgresql").glob("*/bin"), key=lambda path: int(path.parent.name), reverse=True)
    if shutil.which("initdb"):
        candidates.append(Path(shutil.which("initdb")).parent)  # type: ignore[arg-type]
    for folder in candidates:
        if (folder / "initdb").exists() and (folder / "pg_ctl").exists():
            return folder
    pytest.fail("PostgreSQL's initdb and pg_ctl were not found: apt-get install postgresql, or set PG_BIN")


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.fixture
def postgres() -> Iterator[str]:
    """A PostgreSQL server on 127.0.0.1 (trust authentication, nothing beyond loopback); its SQLAlchemy URL."""
    binaries = _server_binaries()
    root = Path(tempfile.mkdtemp(prefix="sb3_diffrep_pg_"))
    as_server_user: list[str] = []
    if os.geteuid() == 0:  # initdb refuses to run as root: run the server as the postgres user
        shutil.chown(root, "postgres")
        as_server_user = ["runuser", "-u", "postgres", "--"]
    root.chmod(0o755)
    data, port = root / "data", _free_port()

    def server(*args: str) -> None:
        subprocess.run([*as_server_user, *args], check=True, capture_output=True, timeout=120)

    server(str(binaries / "initdb"), "-D", str(data), "-A", "trust", "-U", "postgres")
    options = f"-k {root} -h 127.0.0.1 -p {port}"
    server(str(binaries / "pg_ctl"), "-D", str(data), "-o", options, "-l", str(root / "server.log"), "-w", "start")
    try:
        yield f"postgresql+psycopg2://postgres@127.0.0.1:{port}/postgres"
    finally:
        server(str(binaries / "pg_ctl"), "-D", str(data), "-m", "immediate", "-w", "stop")
        shutil.rmtree(root, ignore_errors=True)


@pytest.mark.filterwarnings("ignore::optuna.exceptions.ExperimentalWarning")
def test_postgres_study_survives_a_worker_killed_mid_trial(postgres, tmp_path):
    optuna.create_study(storage=postgres, study_name="shared", direction="maximize")  # the schema, made once
    command = [
        sys.executable, "-m", "sb3_diffrep.zoo", "train", "--algo", ALGO_NAME, "--env", "Pendulum-v1", "-f", "logs",
        "-n", "300", "-optimize", "--max-total-trials", "4", "--n-evaluations", "1", "--eval-episodes", "2",
        "--no-optim-plots", "--storage", postgres, "--study-name", "shared", "--sampler", "random", "--pruner", "none",
        *TINY_PARAMS,
    ]  # fmt: skip
    env = {
        **os.environ,
        "OMP_NUM_THREADS": "1",
        "SB3_DIFFREP_OPTUNA_HEARTBEAT": "1",
        "SB3_DIFFREP_OPTUNA_GRACE": "3",
        "SB3_DIFFREP_OPTUNA_RETRIES": "2",
    }
    workers = []
    for name in ("killed", "survivor"):
        (tmp_path / name).mkdir()
        log = (tmp_path / f"{name}.log").open("w")
        workers.append(subprocess.Popen(command, cwd=tmp_path / name, env=env, stdout=log, stderr=subprocess.STDOUT))
    killed, survivor = workers
    study = optuna.load_study(study_name="shared", storage=postgres)
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and killed.poll() is None:
        running = study.get_trials(deepcopy=False, states=[optuna.trial.TrialState.RUNNING])
        if any(trial.user_attrs.get("worker_pid") == killed.pid for trial in running):
            break
        time.sleep(0.2)
    assert killed.poll() is None, (tmp_path / "killed.log").read_text()[-3000:]
    killed.send_signal(signal.SIGKILL)  # mid-trial: the trial stays RUNNING in the database, its heartbeat stops
    killed.wait()
    survivor.wait(timeout=900)
    assert survivor.returncode == 0, (tmp_path / "survivor.log").read_text()[-3000:]

    trials = study.get_trials(deepcopy=False)
    states = optuna.trial.TrialState
    lost = [trial for trial in trials if trial.user_attrs.get("worker_pid") == killed.pid and trial.state == states.FAIL]
    assert len(lost) == 1, [(trial.number, trial.state, trial.user_attrs) for trial in trials]
    retries = [
        trial for trial in trials if optuna.storages.RetryFailedTrialCallback.retried_trial_number(trial) == lost[0].number
    ]
    # the retry keeps what the lost trial had sampled (the rest was not sampled yet when its worker died)
    assert len(retries) == 1 and retries[0].state == states.COMPLETE and lost[0].params.items() <= retries[0].params.items()
    assert retries[0].user_attrs["worker_pid"] == survivor.pid
    assert not [trial for trial in trials if trial.state == states.RUNNING]
    assert len([trial for trial in trials if trial.state in (states.COMPLETE, states.PRUNED)]) == 4
