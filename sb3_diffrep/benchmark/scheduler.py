"""The (label, env, seed) runs of a benchmark as tasks, and running them on an executor (:mod:`.executors`)."""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path
from typing import Any

from sb3_diffrep.benchmark.executors import Executor, InProcessExecutor
from sb3_diffrep.benchmark.profiles import Label
from sb3_diffrep.benchmark.runinfo import describe_differences, recorded_differences, settings_with_steps
from sb3_diffrep.benchmark.runner import RecordedSettingsError, run_one, run_settings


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
    device: str = "auto"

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
            device=self.device,
        )
        return time.perf_counter() - start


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


def run_tasks(tasks: list[RunTask], executor: Executor | None = None) -> list[str]:
    """
    Run the unfinished tasks (finished ones are skipped; a task with a checkpoint resumes from it).

    :param tasks: The runs
    :param executor: Where they run (:mod:`~sb3_diffrep.benchmark.executors`; ``None``: one after the other here)
    :return: One line per run that failed or is being run by another process (exceptions are reported, not raised;
        ``KeyboardInterrupt`` and other ``BaseException`` stop everything)
    :raises RecordedSettingsError: Before running anything, if runs on record differ from their tasks
        (:func:`check_recorded_settings`)
    """
    check_recorded_settings(tasks)
    todo = [task for task in tasks if not task.done]
    executor = executor or InProcessExecutor()
    print(
        f"{len(tasks) - len(todo)} of {len(tasks)} runs already finished; {len(todo)} to run ({type(executor).__name__})",
        flush=True,
    )
    problems: list[str] = []
    for i, (task, (status, value)) in enumerate(executor.map(todo), 1):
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
