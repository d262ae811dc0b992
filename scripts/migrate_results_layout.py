"""
Move benchmark results from the label-keyed layout (``runs/<env>/<label>/seed<k>.*``, sb3-diffrep 0.2) to the
settings-keyed one (``runs/<env>/<label>@<digest8>/seed<k>.*``, :mod:`sb3_diffrep.benchmark.spec`), and runs filed
under a digest of older code (0.3.0's canonical form of nested settings: mappings in key order,
:func:`sb3_diffrep.benchmark.spec.canonical_repr`) to today's.

The digest of each run is computed from its ``seed<k>.json`` alone, after renaming the settings renamed since
(``feature_updates`` → ``representation_updates``, :data:`sb3_diffrep.common.settings.RENAMED_SETTINGS`) and
rewriting each recorded setting in the canonical form, so a run of today with the same settings lands in the same
folder. Seeds of one label with different settings go to different folders. Nothing else changes: the CSVs move byte
for byte, so every summary number stays the same. Folders whose runs are already where today's digest files them are
left alone, so the script can be run again on a folder that gained old runs (e.g. copied from a campaign worktree on
older code).

    python scripts/migrate_results_layout.py docs/results/*          # then: --summarize each folder
    python scripts/migrate_results_layout.py bench --checkpoint-dir bench/checkpoints   # unfinished runs resume
"""

from __future__ import annotations

import argparse
import ast
import re
import sys
from pathlib import Path

from sb3_diffrep.benchmark.records import read_record, seed_order, write_record
from sb3_diffrep.benchmark.spec import canonical_repr, run_digest
from sb3_diffrep.common.settings import upgrade_setting_names

#: A run's files, in the order they move (``.done`` or ``.stopped``, which mark an ended run, last).
SUFFIXES = (".csv", ".json", ".stopped", ".done")

_CLASS = re.compile(r"<class '([\w.]+)'>")
_CLASS_MARK = "__sb3_diffrep_class__:"


def canonical_text(text: str) -> str:
    """
    :param text: A setting as a run's JSON recorded it (the ``repr`` of a value, or a string setting as it is)
    :return: The same setting in today's canonical form (:func:`~sb3_diffrep.benchmark.spec.canonical_repr`), read
        back with ``ast.literal_eval`` (classes, ``<class 'x.Y'>``, kept as they are): only a mapping's text changes
        (its keys sorted at every depth); anything else, or what is not a literal, is returned as it is
    """
    if "{" not in text:  # no mapping (nor set) in it: written alike then and now, also a string setting ("3e-4")
        return text
    try:
        value = ast.literal_eval(_CLASS.sub(lambda match: repr(_CLASS_MARK + match.group(1)), text))
    except (ValueError, SyntaxError, TypeError, MemoryError, RecursionError):
        return text  # a string setting ("auto", "MlpPolicy") or a repr that is not a literal
    if isinstance(value, str):
        return text
    mark = re.escape(repr(_CLASS_MARK)[0] + _CLASS_MARK)
    return re.sub(mark + r"([\w.]+)'", lambda match: f"<class '{match.group(1)}'>", canonical_repr(value))


def upgraded_record(record: dict) -> dict:
    """
    :return: The record with its settings under their names of today (the package's own mapping), each written in
        today's canonical form (:func:`canonical_text`)
    """
    settings = upgrade_setting_names(record["settings"], warn=False)
    return {**record, "settings": {key: canonical_text(value) for key, value in sorted(settings.items())}}


def migrate_folder(folder: Path, checkpoints: Path | None = None, dry_run: bool = False) -> list[str]:
    """
    :param folder: A label's folder in the old layout (``runs/<env>/<label>``) or in the new one under a digest of
        older code (``runs/<env>/<label>@<digest8>``)
    :param checkpoints: The checkpoint root of the runs (``<root>/<env>/<folder>/seed<k>`` moves to
        ``<root>/<env>/<label>@<digest8>/seed<k>``, so an unfinished run resumes), or ``None``
    :param dry_run: Only say what would move
    :return: One line per moved run
    :raises ValueError: If a run has no JSON, its JSON lacks what the digest needs, or a target exists (checked for
        every run of the folder first: then nothing of the folder moves)
    """
    label = folder.name.partition("@")[0]
    seeds = sorted({path.name.split(".")[0] for suffix in SUFFIXES for path in folder.glob(f"seed*{suffix}")})
    moves = []
    for seed in sorted(seeds, key=lambda name: seed_order(Path(name))):
        json_path = folder / f"{seed}.json"
        if not json_path.exists():
            raise ValueError(f"{folder / seed}: no {json_path.name}, its settings are unknown; nothing of {folder} moved")
        original = read_record(json_path)
        record = upgraded_record(original)
        try:
            digest = run_digest(record)
        except KeyError as error:
            raise ValueError(f"{json_path}: records no {error}; nothing of {folder} moved") from None
        target = folder.parent / f"{label}@{digest}"
        if target == folder:
            if record != original:  # same digest, settings written anew (a setting's text of older code)
                moves.append((seed, record, [(json_path, json_path)]))
            continue
        pairs = [(folder / f"{seed}{suffix}", target / f"{seed}{suffix}") for suffix in SUFFIXES]
        if checkpoints is not None:
            old = checkpoints / folder.parent.name / folder.name / seed
            pairs.append((old, old.parent.with_name(target.name) / seed))
        taken = [str(new) for old, new in pairs if old.exists() and new.exists()]
        if taken:
            raise ValueError(f"{', '.join(taken)} exist(s); nothing of {folder} moved")
        moves.append((seed, record, pairs))
    lines = []
    for seed, record, pairs in moves:
        lines.append(f"{folder / seed} -> {pairs[0][1].parent / seed}")
        for old, new in [] if dry_run else pairs:  # .csv, .json, .stopped/.done (an ended run's mark last), checkpoint
            new.parent.mkdir(parents=True, exist_ok=True)
            if old.suffix == ".json":
                write_record(new, record)
                if old != new:
                    old.unlink()
            elif old.exists():
                old.rename(new)
    for empty in [] if dry_run else [folder, *([checkpoints / folder.parent.name / folder.name] if checkpoints else [])]:
        if empty.is_dir() and not any(empty.iterdir()):
            empty.rmdir()
    return lines


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("results", nargs="+", type=Path, help="results folders (with a runs/ folder)")
    parser.add_argument("--checkpoint-dir", type=Path, help="the runs' checkpoint root (their checkpoints move too)")
    parser.add_argument("--dry-run", action="store_true", help="only say what would move")
    args = parser.parse_args(argv)
    for results in args.results:
        if not (results / "runs").is_dir():
            sys.exit(f"{results}: no runs/ folder")
        for folder in sorted((results / "runs").glob("*/*")):
            if folder.is_dir():
                lines = migrate_folder(folder, args.checkpoint_dir, args.dry_run)
                if lines:
                    print("\n".join(lines))


if __name__ == "__main__":
    main()
