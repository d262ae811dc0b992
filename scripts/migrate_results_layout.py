"""
Move benchmark results from the label-keyed layout (``runs/<env>/<label>/seed<k>.*``, sb3-diffrep 0.2) to the
settings-keyed one (``runs/<env>/<label>@<digest8>/seed<k>.*``, :mod:`sb3_diffrep.benchmark.spec`).

The digest of each run is computed from its ``seed<k>.json`` alone, after renaming the settings renamed since
(``feature_updates`` → ``representation_updates``, :data:`sb3_diffrep.common.settings.RENAMED_SETTINGS`), so a run
of today with the same settings lands in the same folder. Seeds of one label with different settings go to different
folders. Nothing else changes: the CSVs move byte for byte, so every summary number stays the same. Folders already in
the new layout are left alone, so the script can be run again on a folder that gained old-layout runs (e.g. copied from
a campaign worktree on older code).

    python scripts/migrate_results_layout.py docs/results/*          # then: --summarize each folder
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sb3_diffrep.benchmark.records import read_record, seed_order, write_record
from sb3_diffrep.benchmark.spec import run_digest
from sb3_diffrep.common.settings import RENAMED_SETTINGS

#: A run's files, in the order they move (``.done``, which marks a finished run, last).
SUFFIXES = (".csv", ".json", ".done")


def upgraded_record(record: dict) -> dict:
    """:return: The record with its settings under their names of today"""
    settings = {RENAMED_SETTINGS.get(key, key): value for key, value in record["settings"].items()}
    return {**record, "settings": dict(sorted(settings.items()))}


def migrate_folder(folder: Path, dry_run: bool = False) -> list[str]:
    """
    :param folder: A label's folder in the old layout (``runs/<env>/<label>``)
    :param dry_run: Only say what would move
    :return: One line per moved run
    :raises ValueError: If a run has no JSON, or its JSON lacks what the digest needs (nothing of the folder moves)
    """
    seeds = sorted({path.name.split(".")[0] for suffix in SUFFIXES for path in folder.glob(f"seed*{suffix}")})
    moves = []
    for seed in sorted(seeds, key=lambda name: seed_order(Path(name))):
        json_path = folder / f"{seed}.json"
        if not json_path.exists():
            raise ValueError(f"{folder / seed}: no {json_path.name}, its settings are unknown; nothing of {folder} moved")
        record = upgraded_record(read_record(json_path))
        try:
            digest = run_digest(record)
        except KeyError as error:
            raise ValueError(f"{json_path}: records no {error}; nothing of {folder} moved") from None
        moves.append((seed, record, folder.parent / f"{folder.name}@{digest}"))
    lines = []
    for seed, record, target in moves:
        lines.append(f"{folder / seed} -> {target / seed}")
        if dry_run:
            continue
        target.mkdir(exist_ok=True)
        for suffix in SUFFIXES:
            source = folder / f"{seed}{suffix}"
            if (target / source.name).exists():
                raise FileExistsError(f"{target / source.name} exists: {source} not moved")
            if suffix == ".json":
                write_record(target / source.name, record)
                source.unlink()
            elif source.exists():
                source.rename(target / source.name)
    if not dry_run and folder.is_dir() and not any(folder.iterdir()):
        folder.rmdir()
    return lines


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("results", nargs="+", type=Path, help="results folders (with a runs/ folder)")
    parser.add_argument("--dry-run", action="store_true", help="only say what would move")
    args = parser.parse_args(argv)
    for results in args.results:
        if not (results / "runs").is_dir():
            sys.exit(f"{results}: no runs/ folder")
        for folder in sorted((results / "runs").glob("*/*")):
            if folder.is_dir() and "@" not in folder.name:
                print("\n".join(migrate_folder(folder, args.dry_run)))


if __name__ == "__main__":
    main()
