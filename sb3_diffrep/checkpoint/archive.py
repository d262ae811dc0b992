"""
The checkpoint archive: a zip file of named members and a manifest that lists them with their SHA-256.

Layout (format 1)::

    model.zip          the model, as ``model.save`` writes it
    replay_buffer.pkl  the replay buffer (only for off-policy algorithms that have one)
    state.pkl          the random-number states and the environment state
    manifest.json      written last: the format, what the checkpoint holds, and a SHA-256 per member

Writes are atomic: the archive is written to a temporary file in the target folder, flushed to disk and renamed
over the final name, so a crash mid-write leaves the previous file intact. Reads check every member against its
SHA-256, so a truncated or half-written file never loads as a valid checkpoint.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import zipfile
from pathlib import Path
from collections.abc import Callable
from typing import Any, BinaryIO

CHECKPOINT_FORMAT = 1
MANIFEST = "manifest.json"
MODEL = "model.zip"
REPLAY_BUFFER = "replay_buffer.pkl"
STATE = "state.pkl"
#: The members a checkpoint may hold, in the order they are written.
MEMBERS = (MODEL, REPLAY_BUFFER, STATE)
#: The members every checkpoint holds.
REQUIRED_MEMBERS = (MODEL, STATE)


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _fsync_directory(folder: Path) -> None:
    """Make a rename in ``folder`` durable (best effort: not every platform can open a folder)."""
    try:
        descriptor = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(descriptor)
    except OSError:
        pass
    finally:
        os.close(descriptor)


def write_atomically(path: str | os.PathLike, write: Callable[[BinaryIO], object]) -> Path:
    """
    Write a file so that it is either complete or absent: ``write`` fills a temporary file in the same folder, which
    is flushed, fsynced and renamed over ``path``; on any error the temporary file is removed and ``path`` untouched.

    :param path: Target file; its folder is created if needed
    :param write: Writes the content into the open binary handle
    :return: The path written
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    descriptor, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(descriptor, "wb") as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    _fsync_directory(path.parent)
    return path


def write_archive(path: str | os.PathLike, members: dict[str, bytes], info: dict[str, Any]) -> Path:
    """
    Write a checkpoint archive atomically.

    :param path: Target file; its folder is created if needed
    :param members: Content of each member, by name (a subset of :data:`MEMBERS` including :data:`REQUIRED_MEMBERS`)
    :param info: Entries of the manifest besides ``format`` and ``sha256`` (JSON-serialisable)
    :return: The path written
    """
    path = Path(path)
    unknown = sorted(set(members) - set(MEMBERS))
    missing = [name for name in REQUIRED_MEMBERS if name not in members]
    if unknown or missing:
        raise ValueError(f"A checkpoint holds {list(MEMBERS)} ({list(REQUIRED_MEMBERS)} required); got {sorted(members)}")
    ordered = [name for name in MEMBERS if name in members]
    manifest = {"format": CHECKPOINT_FORMAT, **info, "sha256": {name: _sha256(members[name]) for name in ordered}}

    def write_zip(handle: BinaryIO) -> None:
        with zipfile.ZipFile(handle, "w", compression=zipfile.ZIP_DEFLATED) as archive:
            for name in ordered:
                archive.writestr(name, members[name])
            archive.writestr(MANIFEST, json.dumps(manifest, indent=2))  # last: a file without it is incomplete

    return write_atomically(path, write_zip)


def read_checkpoint(path: str | os.PathLike) -> tuple[dict[str, Any], dict[str, bytes]]:
    """
    Read and verify a checkpoint archive.

    :param path: Checkpoint file
    :return: ``(manifest, members)``, ``members`` mapping each member's name to its content
    :raises FileNotFoundError: If there is no file at ``path``
    :raises ValueError: If the file is not a complete, intact checkpoint of a format this version reads
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"No checkpoint at {path}")
    try:
        with zipfile.ZipFile(path) as archive:
            manifest = json.loads(archive.read(MANIFEST))
            members = {name: archive.read(name) for name in manifest["sha256"]}
    except (zipfile.BadZipFile, KeyError, EOFError, json.JSONDecodeError, OSError) as error:
        raise ValueError(f"{path} is not a complete checkpoint (truncated or corrupted): {error}") from error
    if manifest.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path} has checkpoint format {manifest.get('format')!r}; this version reads {CHECKPOINT_FORMAT}")
    missing = [name for name in REQUIRED_MEMBERS if name not in members]
    if missing:
        raise ValueError(f"{path} is not a complete checkpoint: no member {', '.join(missing)}")
    for name, digest in manifest["sha256"].items():
        if _sha256(members[name]) != digest:
            raise ValueError(f"{path}: member {name} does not match its checksum (corrupted checkpoint)")
    return manifest, members
