"""
Where the runs of a campaign run: an :class:`Executor` (:class:`InProcessExecutor`, ``--jobs 1``, the default;
:class:`ProcessPoolExecutor`, ``--jobs N``; :class:`DaskExecutor`, ``--executor dask``) takes run specs and yields
each one's outcome as it ends (:func:`run_all` reports them).

An outcome: ``("done", seconds)``, ``("stopped", text)`` (a callback stopped it short of its budget),
``("finished", text)`` (by another process meanwhile), ``("locked", text)`` (being run by another process) or
``("error", traceback)``: errors a run raises are outcomes, not exceptions.
"""

from __future__ import annotations

import concurrent.futures
import ctypes
import ctypes.util
import multiprocessing
import os
import shutil
import signal
import sys
import tempfile
import time
import traceback
import uuid
from collections.abc import Generator, Iterator
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any, Protocol

import torch as th

from sb3_diffrep.benchmark.runner import RunFinishedError, RunLockedError, run_one
from sb3_diffrep.benchmark.spec import RunSpec

#: ``(status, value)``: see the module docstring.
Outcome = tuple[str, Any]

_PR_SET_PDEATHSIG = 1  # linux/prctl.h


def execute(spec: RunSpec, threads: int = 0, started: Path | None = None) -> Outcome:
    """
    Run one spec where this is called (this process, a pool worker, a dask worker).

    :param spec: The run
    :param threads: torch threads (0: leave torch's setting)
    :param started: A file created first thing, so that the caller knows the run began (a pool's queued call looks
        running before any worker took it)
    :return: Its outcome
    """
    if started is not None:
        started.touch()
    if threads > 0:
        th.set_num_threads(threads)
    start = time.perf_counter()
    try:
        reached = run_one(spec)
        if reached < spec.steps:
            return "stopped", f"stopped by a callback at env step {reached} of {spec.steps}: not finished"
        return "done", time.perf_counter() - start
    except RunFinishedError as error:
        return "finished", str(error)
    except RunLockedError as error:
        return "locked", str(error)
    except Exception:
        return "error", traceback.format_exc()


class Executor(Protocol):
    """Runs specs and yields ``(spec, outcome)`` as each ends (in any order)."""

    def map(self, specs: list[RunSpec]) -> Iterator[tuple[RunSpec, Outcome]]: ...


class InProcessExecutor:
    """One run after the other, in this process (torch's threads as the command set them)."""

    def map(self, specs: list[RunSpec]) -> Iterator[tuple[RunSpec, Outcome]]:
        for spec in specs:
            yield spec, execute(spec)


def _init_pool_worker(parent: int) -> None:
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


class ProcessPoolExecutor:
    """
    The standard library's ``ProcessPoolExecutor``: ``jobs`` runs at a time, one fresh spawned process per run; the
    runs of a worker that died are retried in a new pool, from their last checkpoint.

    :param jobs: Runs at a time
    :param threads: torch threads of each run
    :param max_retries: How often a run whose worker died is tried again (from its last checkpoint)
    """

    def __init__(self, jobs: int, threads: int = 1, max_retries: int = 2) -> None:
        self.jobs, self.threads, self.max_retries = jobs, threads, max_retries

    def map(self, specs: list[RunSpec]) -> Iterator[tuple[RunSpec, Outcome]]:
        attempts = dict.fromkeys(range(len(specs)), 0)
        pending = list(range(len(specs)))
        while pending:
            pending = yield from self._round(specs, pending, attempts)

    def _round(
        self, specs: list[RunSpec], pending: list[int], attempts: dict[int, int]
    ) -> Generator[tuple[RunSpec, Outcome], None, list[int]]:
        """
        Run ``pending`` in one pool until it ends or breaks.

        :return: The runs lost with a dead worker, to try again: those that had started (their worker created their
            ``started`` file, :func:`execute`) are charged a try (a run that kills its worker every time uses up its
            own tries, not the others'); runs still queued are not, also those in the pool's call queue, which
            ``Future.running()`` already reports as running
        """
        marks = Path(tempfile.mkdtemp(prefix="sb3_diffrep_pool_"))
        pool = concurrent.futures.ProcessPoolExecutor(
            max_workers=self.jobs,
            mp_context=multiprocessing.get_context("spawn"),  # no fork of a process that holds torch's threads
            initializer=_init_pool_worker,
            initargs=(os.getpid(),),
            max_tasks_per_child=1,
        )
        finished = False
        try:
            futures = {pool.submit(execute, specs[i], self.threads, marks / str(i)): i for i in pending}
            broken: list[int] = []
            waiting = set(futures)
            while waiting:
                done, waiting = concurrent.futures.wait(waiting, timeout=1.0, return_when=concurrent.futures.FIRST_COMPLETED)
                for future in done:
                    if isinstance(future.exception(), BrokenProcessPool):  # a worker died: every run in the pool is lost
                        broken.append(futures[future])
                    else:
                        yield specs[futures[future]], future.result()
            finished = True
        finally:
            if finished:
                pool.shutdown(wait=True)
            else:  # interrupted (Ctrl-C, the consumer stopped): start no further run, stop the running ones
                for process in list((pool._processes or {}).values()):
                    process.terminate()
                pool.shutdown(wait=False, cancel_futures=True)
            started = {i for i in pending if (marks / str(i)).exists()}
            shutil.rmtree(marks, ignore_errors=True)
        charged = [i for i in broken if i in started] or broken  # none seen running (it died at once): charge all
        lost = []
        for i in sorted(broken):
            attempts[i] += i in charged
            if attempts[i] > self.max_retries:
                yield specs[i], ("error", f"its worker process died ({attempts[i]} tries)")
            else:
                lost.append(i)
        return lost


class DaskExecutor:
    """
    dask.distributed: a ``LocalCluster`` of ``jobs`` single-threaded workers on 127.0.0.1, or the cluster at
    ``scheduler``, whose scheduler reschedules a run lost with its worker (up to ``distributed.scheduler.allowed-failures``
    times): it resumes from its checkpoint (on a path every worker sees). Needs the ``[cluster]`` extra.

    :param jobs: Workers of the ``LocalCluster`` (ignored with ``scheduler``)
    :param threads: torch threads of each run
    :param scheduler: Address of a running scheduler (``tcp://host:8786``, or a scheduler file's path); ``None``:
        start a ``LocalCluster``
    """

    def __init__(self, jobs: int, threads: int = 1, scheduler: str | None = None) -> None:
        self.jobs, self.threads, self.scheduler = jobs, threads, scheduler

    def map(self, specs: list[RunSpec]) -> Iterator[tuple[RunSpec, Outcome]]:
        try:
            from distributed import Client, LocalCluster, as_completed
        except ImportError as error:
            raise ImportError("--executor dask needs dask.distributed: pip install 'sb3-diffrep[cluster]'") from error
        cluster = None  # the LocalCluster started here, if any
        if self.scheduler is None:
            cluster = LocalCluster(
                n_workers=self.jobs, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
            )
            client = Client(cluster)
        else:
            client = Client(scheduler_file=self.scheduler) if os.path.exists(self.scheduler) else Client(self.scheduler)
        # Keys unique to this command: a scheduler merges tasks of equal keys (two campaigns sharing a cluster).
        campaign = uuid.uuid4().hex[:12]
        try:
            keys = [f"run-{campaign}-{i}-{spec.env_id}-{spec.name}-{spec.seed}" for i, spec in enumerate(specs)]
            futures = {
                client.submit(execute, spec, self.threads, key=key): spec for spec, key in zip(specs, keys, strict=True)
            }
            for future in as_completed(futures):
                spec = futures[future]
                try:
                    yield spec, future.result()
                except Exception as error:  # KilledWorker: its workers died more often than the scheduler allows
                    yield spec, ("error", f"{type(error).__name__}: {error}")
        finally:
            client.close()
            if cluster is not None:
                cluster.close()


#: The ``--executor`` choices.
EXECUTORS = ("process", "dask")


def run_all(specs: list[RunSpec], executor: Executor | None = None) -> list[str]:
    """
    Run the specs that have not finished (a run with a checkpoint resumes from it), printing each outcome.

    :param specs: The runs
    :param executor: Where they run (``None``: one after the other here)
    :return: One line per run that failed, stopped early (now or before) or is being run by another process
        (``KeyboardInterrupt`` stops everything)
    """
    todo = [spec for spec in specs if not (spec.done or spec.stopped)]
    executor = executor or InProcessExecutor()
    stopped = [spec for spec in specs if spec.stopped]
    print(
        f"{len(specs) - len(todo)} of {len(specs)} runs already ended ({len(stopped)} of them stopped early); "
        f"{len(todo)} to run ({type(executor).__name__})",
        flush=True,
    )
    problems: list[str] = [f"{spec}: stopped early before (seed<k>.stopped), not run again" for spec in stopped]
    for i, (spec, (status, value)) in enumerate(executor.map(todo), 1):
        if status == "locked":
            problems.append(f"{spec}: being run by another process")
        elif status == "stopped":
            problems.append(f"{spec}: {value}")
        elif status == "error":
            problems.append(f"{spec}: {value.strip().splitlines()[-1]}")
            print(value, file=sys.stderr, flush=True)
        texts = {"done": f"done in {value:.0f} s" if status == "done" else "", "finished": "finished by another process"}
        print(f"[{i}/{len(todo)}] {spec}: {texts.get(status, status.upper())}", flush=True)
    return problems
