"""
Move a label's runs to another label's folder, for when a label's meaning changes (a new default, a renamed
configuration): the runs keep their results and say where they came from.

    python -m sb3_diffrep.benchmark --out docs/results/quick --envs Reacher-v5 \\
        --relabel diffrep_sac_frozen_psi diffrep_sac_loop2024_frozen_psi --why "made with the 2024 SAC loop"

Each run's ``seed<k>.csv``, ``seed<k>.json`` and ``seed<k>.done`` move, and its checkpoint folder with them (an
unfinished run resumes under the new label; a run that has only a checkpoint moves too); the JSON's ``label`` becomes
the new one and its ``relabelled`` list records the move (from, to, why). All the runs of every env move, or none: the
command holds the runs' locks (as a run does) and refuses, before moving anything, a run being run, a seed the new
label already has (results or checkpoint) and a JSON it cannot read. The move does not check the new label's
settings: a run of the new label does, before it counts or resumes them
(:func:`~sb3_diffrep.benchmark.scheduler.check_recorded_settings`, and :func:`~sb3_diffrep.benchmark.runner.run_one`
under the run's lock).
"""

from __future__ import annotations

import contextlib
import dataclasses
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sb3_diffrep.benchmark.runinfo import RunInfoError, read_run_info, seed_order, write_run_info
from sb3_diffrep.benchmark.runner import RunLockedError, run_lock, run_lock_path

#: The files of a run in its label's folder, in the order they move (``.done``, which marks a finished run, last).
RUN_SUFFIXES = (".csv", ".json", ".done")

_LABEL = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")


class RelabelError(ValueError):
    """Runs cannot be moved to the other label (the message names the runs and why)."""


@dataclasses.dataclass
class _Move:
    """One run (a seed on an env) to move: its folders under both labels and its JSON as it will be written."""

    seed: str
    folders: tuple[Path, Path]
    checkpoints: tuple[Path, Path]
    info: dict[str, Any] | None

    def lock_paths(self) -> list[Path]:
        """The locks a run of this seed holds under either label (with its checkpoints; next to its CSV without)."""
        paths = []
        for folder, checkpoints in zip(self.folders, self.checkpoints, strict=True):
            csv_path = folder / f"{self.seed}.csv"
            paths.append(run_lock_path(csv_path, checkpoints / self.seed))
            if run_lock_path(csv_path, None).exists():
                paths.append(run_lock_path(csv_path, None))
        return paths

    def taken(self) -> list[Path]:
        """What the new label already has of this seed."""
        folder, checkpoints = self.folders[1], self.checkpoints[1]
        return [
            path for path in [*(folder / f"{self.seed}{s}" for s in RUN_SUFFIXES), checkpoints / self.seed] if path.exists()
        ]

    def apply(self) -> str:
        """Move the run (checkpoint first, ``.done`` last: a stop half-way leaves a run that resumes or reruns)."""
        (source, target), (source_checkpoints, target_checkpoints) = self.folders, self.checkpoints
        target.mkdir(parents=True, exist_ok=True)
        note = ""
        if (source_checkpoints / self.seed).is_dir():
            target_checkpoints.mkdir(parents=True, exist_ok=True)
            (source_checkpoints / self.seed).rename(target_checkpoints / self.seed)
            note = " (with its checkpoint)"
        for suffix in RUN_SUFFIXES:
            path = source / f"{self.seed}{suffix}"
            if suffix == ".json" and self.info is not None:
                write_run_info(target / path.name, self.info)
                path.unlink()
            elif path.exists():
                path.rename(target / path.name)
        if not (target / f"{self.seed}.done").exists() and not note:
            note = f" (unfinished, no checkpoint under {target_checkpoints.parent.parent}: it will start over)"
        return f"{source / self.seed} -> {target / self.seed}{note}"


def relabel_runs(out: Path, env_ids: Sequence[str], source: str, target: str, why: str, checkpoint_root: Path) -> list[str]:
    """
    Move every run of label ``source`` on the envs to label ``target`` (see the module docstring).

    :param out: Results folder (``<out>/runs/<env>/<label>/``)
    :param env_ids: Gymnasium ids
    :param source: Label the runs are filed under now
    :param target: Label they move to
    :param why: Why they move (recorded in each ``seed<k>.json``)
    :param checkpoint_root: Folder of the run checkpoints (``<root>/<env>/<label>/seed<k>``; the benchmark's
        ``--checkpoint-dir``, default ``<out>/checkpoints``)
    :return: One line per moved run
    :raises RelabelError: If the labels are the same or not folder names, an env id leaves the folder, ``why`` is
        empty, ``source`` has no runs on an env, ``target`` already has a run (or checkpoint) of one of the seeds, or
        a JSON cannot be read (nothing is moved)
    :raises RunLockedError: If one of the runs is being run by another process (nothing is moved)
    """
    for name in (source, target):
        if not _LABEL.fullmatch(name):
            raise RelabelError(f"label {name!r}: not a folder name (ASCII letters, digits, '_', '-', '.')")
    if source == target:
        raise RelabelError(f"--relabel {source} {target}: the same label")
    if not why.strip():
        raise RelabelError("--why: say why the runs move (it is recorded in each run's seed<k>.json)")
    for env_id in env_ids:
        if Path(env_id).is_absolute() or ".." in Path(env_id).parts or not env_id:
            raise RelabelError(f"env {env_id!r}: not an env id (it would leave {out / 'runs'})")
    moves = [move for env_id in env_ids for move in _plan(out, env_id, source, target, checkpoint_root)]
    with contextlib.ExitStack() as locks:
        for path in (path for move in moves for path in move.lock_paths()):
            try:
                locks.enter_context(run_lock(path))
            except RunLockedError as error:
                raise RunLockedError(f"{error}; nothing moved") from None
        # Checked with the locks held: no run of either label starts meanwhile.
        taken = [str(path) for move in moves for path in move.taken()]
        if taken:
            raise RelabelError(f"{target!r} already has runs of the same seeds; nothing moved: {', '.join(taken)}")
        for move in moves:
            move.info = _relabelled_info(move, source, target, why)
        moved = [move.apply() for move in moves]
    for folder in {move.folders[0] for move in moves}:
        if folder.is_dir() and not any(folder.iterdir()):
            folder.rmdir()
    return moved


def _plan(out: Path, env_id: str, source: str, target: str, checkpoint_root: Path) -> list[_Move]:
    """:return: The runs of ``source`` on the env (results files or a checkpoint folder), in seed order"""
    folders = (out / "runs" / env_id / source, out / "runs" / env_id / target)
    checkpoints = (checkpoint_root / env_id / source, checkpoint_root / env_id / target)
    files = [path for suffix in RUN_SUFFIXES for path in folders[0].glob(f"seed*{suffix}")]
    files += [path for path in checkpoints[0].glob("seed*") if path.is_dir()]
    seeds = sorted({path.name.split(".")[0] for path in files}, key=lambda seed: seed_order(Path(seed)))
    if not seeds:
        raise RelabelError(f"{folders[0]}: no runs of {source!r} on {env_id} (nor checkpoints in {checkpoints[0]})")
    return [_Move(seed, folders, checkpoints, None) for seed in seeds]


def _relabelled_info(move: _Move, source: str, target: str, why: str) -> dict[str, Any] | None:
    """:return: The run's JSON with the new label and the move recorded (``None`` if the run has none)"""
    path = move.folders[0] / f"{move.seed}.json"
    if not path.exists():
        return None
    try:
        info = read_run_info(path)
    except RunInfoError as error:
        raise RelabelError(f"{error}; nothing moved") from None
    history = info.get("relabelled", [])
    if not isinstance(history, list):
        raise RelabelError(f"{path}: 'relabelled' is a {type(history).__name__}, not a list; nothing moved")
    return {**info, "label": target, "relabelled": [*history, {"from": source, "to": target, "why": why}]}
