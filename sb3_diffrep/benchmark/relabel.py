"""
Move a label's runs on an env to another label's folder, for when a label's meaning changes (a new default, a renamed
configuration): the runs keep their results and say where they came from.

    python -m sb3_diffrep.benchmark --out docs/results/quick --envs Reacher-v5 \\
        --relabel diffrep_sac_frozen_psi diffrep_sac_loop2024_frozen_psi --why "made with the 2024 SAC loop"

Each run's ``seed<k>.csv``, ``seed<k>.json`` and ``seed<k>.done`` move, and its checkpoint folder with them (an
unfinished run resumes under the new label); the JSON's ``label`` becomes the new one and its ``relabelled`` list
records the move (from, to, why). Nothing moves if a run is being run (its lock is held) or if the new label's folder
already holds a run of the same seed. The move does not check the new label's settings: the next command that runs
the new label does (:func:`~sb3_diffrep.benchmark.scheduler.check_recorded_settings`).
"""

from __future__ import annotations

import contextlib
import re
import shutil
from pathlib import Path

from sb3_diffrep.benchmark.runinfo import read_run_info, write_run_info
from sb3_diffrep.benchmark.runner import RunLockedError, run_lock

#: The files of a run in its label's folder, in the order they move (``.done``, which marks a finished run, last).
RUN_SUFFIXES = (".csv", ".json", ".done")

_LABEL = re.compile(r"[A-Za-z0-9][\w.-]*")


class RelabelError(ValueError):
    """Runs cannot be moved to the other label (the message names the runs and why)."""


def relabel_runs(out: Path, env_id: str, source: str, target: str, why: str, checkpoint_root: Path | None = None) -> list[str]:
    """
    Move every run of label ``source`` on ``env_id`` to label ``target`` (see the module docstring).

    :param out: Results folder (``<out>/runs/<env>/<label>/``)
    :param env_id: Gymnasium id
    :param source: Label the runs are filed under now
    :param target: Label they move to
    :param why: Why they move (recorded in each ``seed<k>.json``)
    :param checkpoint_root: Folder of the run checkpoints (default: ``<out>/checkpoints``)
    :return: One line per moved run
    :raises RelabelError: If the labels are the same or not folder names, ``why`` is empty, ``source`` has no runs on
        the env, or ``target`` already holds a run of one of the seeds (nothing is moved)
    :raises RunLockedError: If one of the runs is being run by another process (nothing is moved)
    """
    for name in (source, target):
        if not _LABEL.fullmatch(name):
            raise RelabelError(f"label {name!r}: not a folder name (letters, digits, '_', '-', '.')")
    if source == target:
        raise RelabelError(f"--relabel {source} {target}: the same label")
    if not why.strip():
        raise RelabelError("--why: say why the runs move (it is recorded in each run's seed<k>.json)")
    checkpoint_root = checkpoint_root if checkpoint_root is not None else out / "checkpoints"
    folders = {label: out / "runs" / env_id / label for label in (source, target)}
    checkpoints = {label: checkpoint_root / env_id / label for label in (source, target)}
    seeds = sorted({path.stem for suffix in RUN_SUFFIXES for path in folders[source].glob(f"seed*{suffix}")})
    if not seeds:
        raise RelabelError(f"{folders[source]}: no runs of {source!r} on {env_id}")
    taken = [
        str(path)
        for seed in seeds
        for path in [*(folders[target] / f"{seed}{suffix}" for suffix in RUN_SUFFIXES), checkpoints[target] / seed]
        if path.exists()
    ]
    if taken:
        raise RelabelError(f"{target!r} on {env_id} already has runs of the same seeds; nothing moved: {', '.join(taken)}")
    moved = []
    with contextlib.ExitStack() as locks:
        for seed in seeds:  # the locks a run holds (runner.run_one), both labels' (no run may start meanwhile)
            for label in (source, target):
                # the benchmark's runs lock with their checkpoints; a run without a checkpoint folder next to its CSV
                paths = [checkpoints[label] / f"{seed}.lock", folders[label] / f"{seed}.lock"]
                for lock in [paths[0], *(path for path in paths[1:] if path.exists())]:
                    try:
                        locks.enter_context(run_lock(lock))
                    except RunLockedError as error:
                        raise RunLockedError(f"{error}; nothing moved") from None
        for seed in seeds:
            moved.append(_move_run(folders, checkpoints, source, target, seed, why))
    if not any(folders[source].iterdir()):
        folders[source].rmdir()
    return moved


def _move_run(folders: dict[str, Path], checkpoints: dict[str, Path], source: str, target: str, seed: str, why: str) -> str:
    folders[target].mkdir(parents=True, exist_ok=True)
    for suffix in RUN_SUFFIXES:
        path = folders[source] / f"{seed}{suffix}"
        if not path.exists():
            continue
        if suffix == ".json":
            info = read_run_info(path)
            info["label"] = target
            info["relabelled"] = [*info.get("relabelled", []), {"from": source, "to": target, "why": why}]
            write_run_info(folders[target] / path.name, info)
            path.unlink()
        else:
            path.replace(folders[target] / path.name)
    checkpoint = checkpoints[source] / seed
    note = ""
    if checkpoint.is_dir():
        checkpoints[target].mkdir(parents=True, exist_ok=True)
        shutil.move(checkpoint, checkpoints[target] / seed)
        note = " (with its checkpoint)"
    finished = (folders[target] / f"{seed}.done").exists()
    return f"{folders[source] / seed} -> {folders[target] / seed}{note}{'' if finished else ' (unfinished)'}"
