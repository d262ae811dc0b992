"""
Provenance of a run: ``seed<k>.json`` next to its CSV, with the commit(s) it ran on, the software versions and the
effective settings, so that committed results name their code.
"""

from __future__ import annotations

import json
import platform
import subprocess
from importlib import metadata
from pathlib import Path
from typing import Any

import torch as th

_PACKAGES = ("sb3-diffrep", "stable-baselines3", "sb3-contrib", "rl_zoo3", "gymnasium", "mujoco", "torch", "numpy")


def git_commit() -> dict[str, Any]:
    """
    :return: ``{"commit": <HEAD of the checkout the package runs from>, "dirty": <tracked files modified>}``;
        ``commit`` is ``None`` outside a git checkout (e.g. an installed wheel)
    """
    folder = Path(__file__).resolve().parent

    def git(*args: str) -> str:
        return subprocess.run(["git", *args], cwd=folder, capture_output=True, text=True, check=True, timeout=30).stdout

    try:
        commit = git("rev-parse", "HEAD").strip()
        dirty = bool(git("status", "--porcelain", "--untracked-files=no").strip())
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}
    return {"commit": commit, "dirty": dirty}


def _versions() -> dict[str, str | None]:
    versions: dict[str, str | None] = {"python": platform.python_version()}
    for name in _PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return versions


class RunInfoError(ValueError):
    """A ``seed<k>.json`` that cannot be read (not UTF-8 JSON, not an object) or lacks what a run records."""


def read_run_info(path: Path) -> dict[str, Any]:
    """
    :param path: A run's ``seed<k>.json``
    :return: Its content
    :raises RunInfoError: If it cannot be read or is not a UTF-8 JSON object (the message names the file)
    """
    try:
        info = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as error:
        raise RunInfoError(f"{path}: unreadable ({error})") from error
    if not isinstance(info, dict):
        raise RunInfoError(f"{path}: unreadable (a JSON {type(info).__name__}, not an object)")
    return info


def write_run_info(path: Path, info: dict[str, Any]) -> None:
    """
    Write a run's ``seed<k>.json``: aside, then renamed over the old file, so that another command reading it (its
    settings check, a summary) never sees half a file.

    :param path: The JSON file (its folder is created)
    :param info: Its content
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.name + ".partial")
    partial.write_text(json.dumps(info, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    partial.replace(path)


def recorded_settings(info: dict[str, Any], path: Path | str = "seed<k>.json") -> dict[str, str]:
    """
    :param info: A run's ``seed<k>.json`` (:func:`read_run_info`)
    :param path: Its file, for the error message
    :return: The effective settings the run recorded (:func:`describe_settings`) and its env steps under ``"steps"``:
        what a run with the same label, env and seed must match to continue or count with it
    :raises RunInfoError: If the JSON records no settings or no steps
    """
    if not isinstance(info.get("settings"), dict) or "steps" not in info:
        raise RunInfoError(f"{path}: records no settings or no steps")
    return settings_with_steps(info["settings"], info["steps"])


def settings_with_steps(settings: dict[str, str], steps: int | str) -> dict[str, str]:
    """
    :return: A run's settings (:func:`describe_settings`) and its env steps under ``"steps"``: the form in which
        recorded and current settings are compared (:func:`recorded_differences`)
    """
    return {**settings, "steps": str(steps)}


def settings_differences(recorded: dict[str, str], now: dict[str, str]) -> dict[str, tuple[str | None, str | None]]:
    """
    :param recorded: Settings a run recorded (:func:`recorded_settings`)
    :param now: The settings it would run with now, in the same form
    :return: Setting → (recorded, now) for every setting that differs (``None``: not set on that side)
    """
    keys = sorted(recorded.keys() | now.keys())
    return {key: (recorded.get(key), now.get(key)) for key in keys if recorded.get(key) != now.get(key)}


def recorded_differences(path: Path, now: dict[str, str]) -> dict[str, tuple[str | None, str | None]]:
    """
    :param path: A run's ``seed<k>.json`` (finished or not)
    :param now: The settings the run would have now, with its env steps (:func:`settings_with_steps`)
    :return: What the JSON records differently (:func:`settings_differences`); ``{"settings": ("unreadable" or
        "not recorded", "the label's")}`` for a JSON that cannot be read or records no settings; empty when there is no
        JSON or nothing differs
    """
    if not path.exists():
        return {}
    try:
        info = read_run_info(path)
    except RunInfoError:
        return {"settings": ("unreadable", "the label's")}
    try:
        return settings_differences(recorded_settings(info, path), now)
    except RunInfoError:
        return {"settings": ("not recorded", "the label's")}


def describe_differences(differences: dict[str, tuple[str | None, str | None]]) -> str:
    """:return: ``"<key> '<recorded>' recorded, '<now>' now; ..."`` (see :func:`recorded_differences`)"""
    return "; ".join(f"{key} {then!r} recorded, {now!r} now" for key, (then, now) in differences.items())


def seed_order(path: Path) -> tuple[int, str]:
    """:return: Sort key of a run's file (``seed<k>.csv``, ``seed<k>.json``, ...): seeds in numeric order"""
    digits = path.name.split(".")[0].removeprefix("seed")
    return (int(digits), path.name) if digits.isdigit() else (-1, path.name)


def finished_run_infos(folder: Path) -> list[dict[str, Any]]:
    """
    :param folder: A label's run folder (``<out>/runs/<env>/<label>``)
    :return: The ``seed<k>.json`` of its finished runs, in seed order
    :raises RunInfoError: If one of its JSON files cannot be read
    """
    infos = [read_run_info(path) for path in sorted(folder.glob("seed*.json"), key=seed_order)]
    return [info for info in infos if info.get("finished")]


def describe_settings(settings: dict[str, Any]) -> dict[str, str]:
    """:return: The settings as strings (``repr``), for the JSON and the summary"""
    return {key: value if isinstance(value, str) else repr(value) for key, value in sorted(settings.items())}


class RunInfo:
    """
    The ``seed<k>.json`` of a run: created (or, for a resumed run, extended) when the run starts, marked finished at
    the end. Every start appends a session (its step, commit, dirty flag, torch threads), so a run resumed on other
    code says so.

    :param path: The JSON file
    :param info: The run's description (label, algorithm class, env, seed, steps, evaluation, settings)
    :param sessions: The sessions so far as the run's checkpoint saved them (``sessions``), used when the JSON is gone
        (results folders are not all kept between sittings: an unfinished run's JSON is not committed, its checkpoint
        is kept); the JSON's own list wins when it exists (it also holds sessions that ended before a checkpoint)
    """

    def __init__(self, path: Path, info: dict[str, Any], sessions: list[dict[str, Any]] | None = None) -> None:
        self.path = path
        previous = read_run_info(path) if path.exists() else {"sessions": list(sessions or [])}
        self.data: dict[str, Any] = {**info, "sessions": previous.get("sessions", []), "finished": False}
        if "relabelled" in previous:  # the run was moved to another label's folder (with the same settings)
            self.data["relabelled"] = previous["relabelled"]

    @property
    def sessions(self) -> list[dict[str, Any]]:
        """The sessions recorded so far (saved with each run checkpoint)."""
        return self.data["sessions"]

    def start(self, step: int) -> None:
        """Record a session starting at env step ``step`` (0, or the checkpoint it resumes from)."""
        session = {"from_step": step, **git_commit(), "torch_threads": th.get_num_threads(), "versions": _versions()}
        self.data["sessions"].append(session)
        self.data["commit"] = session["commit"]
        self._write()

    def finish(self) -> None:
        """Mark the run finished."""
        self.data["finished"] = True
        self._write()

    def _write(self) -> None:
        write_run_info(self.path, self.data)
