"""Running the (label, env, seed) runs of a benchmark: in this process, or in parallel worker processes."""

from __future__ import annotations

import ctypes
import ctypes.util
import dataclasses
import multiprocessing
import os
import signal
import sys
import time
import traceback
from collections.abc import Iterator
from multiprocessing.connection import Connection, wait
from pathlib import Path
from typing import Any

import torch as th

from sb3_diffrep.benchmark.profiles import Label
from sb3_diffrep.benchmark.runinfo import describe_differences, recorded_differences, settings_with_steps
from sb3_diffrep.benchmark.runner import RecordedSettingsError, RunFinishedError, RunLockedError, run_one, run_settings

_PR_SET_PDEATHSIG = 1  # linux/prctl.h


@dataclasses.dataclass(frozen=True)
class RunTask:
    """Everything one run needs (picklable: it is sent to worker processes)."""

    name: str
    label: Label
    env_id: str
    seed: int
    steps: int
    eval_freq: int
    eval_episodes: int
    out: Path
    checkpoint_root: Path
    checkpoint_freq: int
    overrides: dict[str, Any] = dataclasses.field(default_factory=dict, hash=False)

    @property
    def csv_path(self) -> Path:
        """The run's CSV: ``<out>/runs/<env>/<label>/seed<k>.csv``."""
        return self.out / "runs" / self.env_id / self.name / f"seed{self.seed}.csv"

    @property
    def checkpoint_dir(self) -> Path:
        """The run's checkpoint folder: ``<checkpoint root>/<env>/<label>/seed<k>``."""
        return self.checkpoint_root / self.env_id / self.name / f"seed{self.seed}"

    @property
    def done(self) -> bool:
        """Whether the run finished (``<csv>.done``)."""
        return self.csv_path.with_suffix(".done").exists()

    def __str__(self) -> str:
        return f"{self.env_id} {self.name} seed {self.seed} ({self.steps} steps)"

    def recorded_differences(self) -> dict[str, tuple[str | None, str | None]]:
        """
        :return: What the run's ``seed<k>.json`` (finished or not) records differently from what the task would run
            now: setting (or ``steps``) → (recorded, now); ``{"settings": ("unreadable" or "not recorded", ...)}`` for
            a JSON that cannot be read or records no settings; empty when there is no JSON or nothing differs
        """
        json_path = self.csv_path.with_suffix(".json")
        if not json_path.exists():  # nothing on record: the envs need not be built
            return {}
        now = run_settings(self.label, self.env_id, self.seed, self.steps, self.overrides)
        return recorded_differences(json_path, settings_with_steps(now, self.steps))

    def run(self) -> float:
        """:return: Seconds the run took (from its checkpoint, if it resumed)"""
        start = time.perf_counter()
        run_one(
            self.label,
            self.env_id,
            self.seed,
            self.steps,
            self.eval_freq,
            self.eval_episodes,
            self.csv_path,
            overrides=self.overrides,
            checkpoint_dir=self.checkpoint_dir,
            checkpoint_freq=self.checkpoint_freq,
        )
        return time.perf_counter() - start


def _die_with_parent(parent: int) -> None:
    """
    On Linux, have the kernel kill this worker when the command's process dies (``kill -9``, a crash), so that its run
    stops with it and resumes from its checkpoint when the command is run again, instead of running on as an orphan.
    """
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    except (OSError, AttributeError):  # not Linux: orphaned workers finish their run (the run lock keeps it single)
        return
    if os.getppid() != parent:  # the parent died before prctl
        os._exit(1)


def _worker(task: RunTask, threads: int, connection: Connection, parent: int) -> None:
    """Run ``task`` in this (worker) process and send ``("done", seconds)``, ``("finished", text)`` (by another
    process meanwhile), ``("locked", text)`` or ``("error", text)``."""
    _die_with_parent(parent)
    th.set_num_threads(threads)
    try:
        connection.send(("done", task.run()))
    except RunFinishedError as error:
        connection.send(("finished", str(error)))
    except RunLockedError as error:
        connection.send(("locked", str(error)))
    except Exception:
        connection.send(("error", traceback.format_exc()))
    finally:
        connection.close()


def _run_in_processes(todo: list[RunTask], jobs: int, threads: int) -> Iterator[tuple[RunTask, str, Any]]:
    """
    Run each task in its own process (spawned: no fork of a process that holds torch's thread pools), ``jobs`` at a
    time. A fresh process per run keeps the peak-memory column the run's own.

    :return: ``(task, status, value)`` as runs end: ``("done", seconds)``, ``("finished", text)``, ``("locked", text)``
        or ``("error", text)``
    """
    context = multiprocessing.get_context("spawn")
    pending = list(todo)
    running: dict[Any, tuple[Any, RunTask, Connection]] = {}
    while pending or running:
        while pending and len(running) < jobs:
            task = pending.pop(0)
            receiver, sender = context.Pipe(duplex=False)
            process = context.Process(target=_worker, args=(task, threads, sender, os.getpid()), name=str(task))
            process.start()
            sender.close()
            running[process.sentinel] = (process, task, receiver)
        for sentinel in wait(list(running)):
            process, task, receiver = running.pop(sentinel)
            process.join()
            status, value = receiver.recv() if receiver.poll() else ("error", f"worker exited with code {process.exitcode}")
            receiver.close()
            yield task, status, value


def check_recorded_settings(tasks: list[RunTask]) -> None:
    """
    Refuse results made with other settings than the tasks' (a label whose entry or overrides changed since its runs
    were made): a finished run would be counted as the new label's, an unfinished one would resume the old settings.
    A task whose settings cannot be prepared here is named on stderr and left to its run, which reports the error.

    :param tasks: The runs of a command
    :raises RecordedSettingsError: Naming every such run and what differs
    """
    stale = []
    for task in tasks:
        try:
            differences = task.recorded_differences()
        except Exception as error:  # its run reports it (run_tasks reports errors, does not raise them)
            print(f"{task}: recorded settings not checked ({type(error).__name__}: {error})", file=sys.stderr, flush=True)
            continue
        if differences:
            stale.append((task, differences))
    if stale:
        lines = [
            f"{task.csv_path.parent / task.csv_path.stem}: {describe_differences(differences)}" for task, differences in stale
        ]
        raise RecordedSettingsError(
            f"{len(stale)} run(s) in the results folder were made with other settings than their label's now; move "
            "them to a label of their own (or delete them) and run again:\n" + "\n".join(lines)
        )


def run_tasks(tasks: list[RunTask], jobs: int = 1, threads: int = 1) -> list[str]:
    """
    Run the unfinished tasks (finished ones are skipped; a task with a checkpoint resumes from it).

    :param tasks: The runs
    :param jobs: Runs at a time, each in its own worker process (1: one after the other in this process)
    :param threads: torch threads of each worker process
    :return: One line per run that failed or is being run by another process (exceptions are reported, not raised;
        ``KeyboardInterrupt`` and other ``BaseException`` stop everything)
    :raises RecordedSettingsError: Before running anything, if runs on record differ from their tasks
        (:func:`check_recorded_settings`)
    """
    check_recorded_settings(tasks)
    todo = [task for task in tasks if not task.done]
    print(f"{len(tasks) - len(todo)} of {len(tasks)} runs already finished; {len(todo)} to run with {jobs} job(s)", flush=True)
    problems: list[str] = []
    for i, (task, status, value) in enumerate(_run_here(todo) if jobs <= 1 else _run_in_processes(todo, jobs, threads), 1):
        if status == "locked":
            problems.append(f"{task}: being run by another process")
        elif status == "error":
            problems.append(f"{task}: {value.strip().splitlines()[-1]}")
            print(value, file=sys.stderr, flush=True)
        if status == "done":
            outcome = f"done in {value:.0f} s"
        elif status == "finished":
            outcome = "finished by another process"
        else:
            outcome = status.upper()
        print(f"[{i}/{len(todo)}] {task}: {outcome}", flush=True)
    return problems


def _run_here(todo: list[RunTask]) -> Iterator[tuple[RunTask, str, Any]]:
    for task in todo:
        try:
            yield task, "done", task.run()
        except RunFinishedError as error:
            yield task, "finished", str(error)
        except RunLockedError as error:
            yield task, "locked", str(error)
        except Exception:
            yield task, "error", traceback.format_exc()
