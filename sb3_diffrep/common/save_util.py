"""
Reading what a saved model holds before SB3's ``load`` builds it: the ``data`` entry of the ``.zip`` alone (the
parameters are read once, by ``load``), for the checks that must come first (the class that loads a file, the load
overrides that would need other modules than the saved ones).
"""

from __future__ import annotations

import io
import json
import pathlib
import zipfile
from typing import Any

from stable_baselines3.common.save_util import json_to_data

__all__ = ["saved_attributes", "saved_data", "zip_path"]


def zip_path(path: str | pathlib.Path) -> pathlib.Path:
    """:return: ``path``, or ``path`` with ``.zip`` appended where only that exists (SB3's ``load`` tries both)"""
    path = pathlib.Path(path)
    with_suffix = path.with_name(path.name + ".zip")
    return with_suffix if not path.is_file() and with_suffix.is_file() else path


def _data_json(path: str | pathlib.Path | io.BufferedIOBase) -> str | None:
    """
    :return: The ``data`` entry of a saved model as JSON text, or ``None`` where it has none
    :raises zipfile.BadZipFile: If ``path`` is no zip archive
    :raises OSError: If it cannot be read
    """
    if isinstance(path, str | pathlib.Path):
        with zipfile.ZipFile(zip_path(path)) as archive:
            return archive.read("data").decode() if "data" in archive.namelist() else None
    position = path.tell()
    try:
        with zipfile.ZipFile(path) as archive:  # a file object passed in is left open
            return archive.read("data").decode() if "data" in archive.namelist() else None
    finally:
        path.seek(position)


def saved_data(path: str | pathlib.Path | io.BufferedIOBase) -> dict[str, Any]:
    """
    The saved model's attributes, deserialised as SB3's ``load`` deserialises them (classes, spaces, schedules).

    :param path: A saved model (``.zip``; the suffix may be left out), or a seekable file object of one
    :return: Its attributes by name (empty if it has no ``data`` entry)
    :raises zipfile.BadZipFile: If ``path`` is no zip archive
    :raises OSError: If it cannot be read
    """
    text = _data_json(path)
    return json_to_data(text) if text is not None else {}


def saved_attributes(path: str | pathlib.Path | io.BufferedIOBase) -> dict[str, Any]:
    """
    The saved model's attributes that are plain JSON values (numbers, strings, booleans, ``None``), nothing
    deserialised; empty where the file cannot be read here (a missing file, a stream that cannot seek: ``load`` then
    reads it, or reports the error, itself).

    :param path: A saved model (``.zip``; the suffix may be left out), or a file object of one
    :return: Those attributes by name
    """
    if isinstance(path, io.IOBase) and not path.seekable():
        return {}
    try:
        text = _data_json(path)
    except (OSError, zipfile.BadZipFile):
        return {}
    values = json.loads(text) if text is not None else {}
    return {key: value for key, value in values.items() if value is None or isinstance(value, bool | int | float | str)}
