"""
What ``pip install`` of a release gives: the wheel and the sdist built from this tree hold every package and data file,
pass ``twine check``, and install into a fresh virtual environment where the three algorithms import and
``diffrep-zoo`` trains (an editable install, which every other test uses, cannot show a package missing from the wheel).

Needs the package index (the build's isolated environment, the dependencies of the wheel): without it the test fails,
it is not skipped. pip's cache makes the installs after the first one fast.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tarfile
import time
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "sb3_diffrep"
#: Installed first into the fresh environment: the CPU build (a plain ``torch`` requirement would download CUDA's).
TORCH = "torch==2.13.0"
#: Per command, so that a hung install fails the test instead of stopping the suite.
TIMEOUT_S = 1200

#: Run with ``python -I`` from a folder outside the checkout: prints the package's file, version and shipped YAMLs.
IMPORT_CHECK = """
import sb3_diffrep
from sb3_diffrep import DiffRepCrossQ, DiffRepSAC, DiffRepTD3
from sb3_diffrep.registry import DIFFREP_ALGORITHMS
from sb3_diffrep.zoo import shipped_config_path

assert {DiffRepSAC, DiffRepCrossQ, DiffRepTD3} <= set(DIFFREP_ALGORITHMS.values())
print(sb3_diffrep.__version__)
print(sb3_diffrep.__file__)
for algo in DIFFREP_ALGORITHMS:
    print(shipped_config_path(algo))
"""


def _run(command: list[str | Path], cwd: Path, env: dict[str, str], timings: dict[str, float], step: str) -> str:
    """
    :param command: The command, run to completion (at most :data:`TIMEOUT_S`); a non-zero exit fails the test
    :param cwd: Its working directory
    :param env: Its environment
    :param timings: Receives the seconds it took, under ``step``
    :param step: Its name, in the failure message and in ``timings``
    :return: Its standard output
    """
    start = time.perf_counter()
    result = subprocess.run(
        [str(part) for part in command], cwd=cwd, env=env, capture_output=True, text=True, timeout=TIMEOUT_S
    )
    timings[step] = round(time.perf_counter() - start, 1)
    output = f"{result.stdout}\n{result.stderr}"
    assert result.returncode == 0, f"{step}: {' '.join(map(str, command))} exited {result.returncode}:\n{output[-6000:]}"
    return result.stdout


def _copy_tree(destination: Path) -> Path:
    """
    Copy what a clone of the checkout would hold, with its uncommitted changes (tracked files and untracked ones that
    git does not ignore; no virtual environment, such as CI's ``.ci-venv``), so that the build writes its ``build/``
    and ``*.egg-info`` into the copy, never into the checkout that other tests and processes use.

    :param destination: An empty folder
    :return: ``destination``
    """
    listing = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert listing.returncode == 0, f"the packaging test copies the checkout's files as git lists them: {listing.stderr}"
    paths = [Path(name) for name in listing.stdout.split("\0") if name]
    venvs = {path.parent for path in paths if path.name == "pyvenv.cfg"}
    for path in paths:
        if venvs.intersection(path.parents):
            continue
        target = destination / path
        target.parent.mkdir(parents=True, exist_ok=True)
        try:
            shutil.copy2(ROOT / path, target, follow_symlinks=False)
        except FileNotFoundError:  # tracked but deleted in the work tree (or while copying)
            continue
    return destination


def _expected_files(tree: Path) -> tuple[set[str], set[str], set[str]]:
    """
    :param tree: A copy of the source tree
    :return: The packages (every folder under ``sb3_diffrep/`` with an ``__init__.py``), the files the wheel must hold
        (every module and the data files: the zoo YAMLs, the benchmark profiles, ``version.txt``, ``py.typed``) and
        those the sdist must hold (the same and the build's configuration)
    """
    source = tree / PACKAGE
    packages = {".".join(init.parent.relative_to(tree).parts) for init in source.rglob("__init__.py")}
    in_package = {module.relative_to(tree).as_posix() for module in source.rglob("*.py")}
    in_package |= {f"{PACKAGE}/benchmark/profiles.yml", f"{PACKAGE}/version.txt", f"{PACKAGE}/py.typed"}
    configs = sorted(config.relative_to(tree).as_posix() for config in (source / "zoo_hyperparams").glob("*.yml"))
    assert len(configs) >= 3, f"expected the zoo YAMLs of the three algorithms in {source / 'zoo_hyperparams'}"
    in_wheel = in_package | set(configs)
    return packages, in_wheel, in_wheel | {"pyproject.toml", "README.md"}


def _check_import(
    python: Path, venv: Path, elsewhere: Path, env: dict[str, str], version: str, timings: dict[str, float], step: str
) -> None:
    """
    :param python: The fresh environment's interpreter
    :param venv: That environment (the imported package and its YAMLs must be inside it)
    :param elsewhere: A folder outside the checkout, the working directory
    :param env: The environment of the command
    :param version: The expected ``__version__``
    :param timings: Receives the seconds it took
    :param step: The name of the step
    """
    lines = _run([python, "-I", "-c", IMPORT_CHECK], elsewhere, env, timings, step).splitlines()
    assert lines[0] == version, f"{step}: version {lines[0]}, expected {version}"
    assert len(lines) >= 5, f"{step}: expected the package's file and the three algorithms' YAMLs, got {lines[1:]}"
    for path in lines[1:]:
        assert Path(path).resolve().is_relative_to(venv.resolve()), f"{step}: {path} is not inside the new environment {venv}"


def test_wheel_and_sdist_install_import_and_train(tmp_path: Path) -> None:
    """Build from a copy of the tree, check both distributions, install each into a fresh venv, import and train."""
    timings: dict[str, float] = {}
    env = {key: value for key, value in os.environ.items() if key not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    env["OMP_NUM_THREADS"] = "1"
    tree = _copy_tree(tmp_path / "tree")
    version = (tree / PACKAGE / "version.txt").read_text().strip()
    packages, wheel_files, sdist_files = _expected_files(tree)

    dist = tmp_path / "dist"
    _run([sys.executable, "-m", "build", "--outdir", dist, tree], tree, env, timings, "build")  # the wheel from the sdist
    wheels, sdists = sorted(dist.glob("*.whl")), sorted(dist.glob("*.tar.gz"))
    assert [wheel.name for wheel in wheels] == [f"{PACKAGE}-{version}-py3-none-any.whl"], wheels
    assert [sdist.name for sdist in sdists] == [f"{PACKAGE}-{version}.tar.gz"], sdists
    wheel, sdist = wheels[0], sdists[0]
    _run([sys.executable, "-m", "twine", "check", "--strict", wheel, sdist], tmp_path, env, timings, "twine check")

    with zipfile.ZipFile(wheel) as archive:
        in_wheel = set(archive.namelist())
    wheel_packages = {
        name.removesuffix("/__init__.py").replace("/", ".") for name in in_wheel if name.endswith("/__init__.py")
    }
    assert packages <= wheel_packages, f"packages missing from the wheel: {sorted(packages - wheel_packages)}"
    assert wheel_files <= in_wheel, f"files missing from the wheel: {sorted(wheel_files - in_wheel)}"
    with tarfile.open(sdist) as archive:
        in_sdist = {name.removeprefix(f"{PACKAGE}-{version}/") for name in archive.getnames()}
    assert sdist_files <= in_sdist, f"files missing from the sdist: {sorted(sdist_files - in_sdist)}"

    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", venv], tmp_path, env, timings, "venv")
    python = venv / "bin" / "python"
    pip: list[str | Path] = [python, "-m", "pip", "install", "--no-compile"]
    _run([*pip, TORCH], tmp_path, env, timings, "pip install torch")
    _run([*pip, wheel], tmp_path, env, timings, "pip install wheel")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    _check_import(python, venv, elsewhere, env, version, timings, "import (wheel)")
    logs = tmp_path / "logs"
    train: list[str | Path] = [
        venv / "bin" / "diffrep-zoo",
        "train",
        "--algo",
        "diffrep_td3",
        "--env",
        "Pendulum-v1",
        "-n",
        "300",
        "-f",
        logs,
    ]
    _run([*train, "--seed", "0"], elsewhere, env, timings, "diffrep-zoo train")
    models = sorted(logs.glob("diffrep_td3/Pendulum-v1_*/Pendulum-v1.zip"))
    assert models, f"diffrep-zoo train saved no model under {logs}: {sorted(map(str, logs.rglob('*')))}"

    _run([*pip, "--force-reinstall", "--no-deps", sdist], tmp_path, env, timings, "pip install sdist")
    _check_import(python, venv, elsewhere, env, version, timings, "import (sdist)")
    print(f"packaging steps (s): {timings}")
