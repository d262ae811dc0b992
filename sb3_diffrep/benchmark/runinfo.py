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
        previous = json.loads(path.read_text()) if path.exists() else {"sessions": list(sessions or [])}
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
        # Written aside and renamed over the old file: another command reading it (its settings check) never sees
        # half a file.
        self.path.parent.mkdir(parents=True, exist_ok=True)
        partial = self.path.with_name(self.path.name + ".partial")
        partial.write_text(json.dumps(self.data, indent=2, sort_keys=True) + "\n")
        partial.replace(self.path)
