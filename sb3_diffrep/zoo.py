"""
rl-baselines3-zoo entry point that knows ``diffrep_sac``.

rl_zoo3 2.9 has no plugin mechanism: ``--algo`` choices are read from ``rl_zoo3.ALGOS`` when the parser is built,
and the default hyperparameter file is looked up inside the rl_zoo3 package. This module registers DiffRepSAC
in the zoo's tables (the mechanism the zoo documents for SBX), points ``train`` at our shipped
``zoo_hyperparams/diffrep_sac.yml`` when no ``-conf/--conf-file`` is given, then hands over to the zoo
unchanged. Every zoo flag passes through, and the stock algorithms (sac, tqc, crossq, ...) work the same way.

Usage::

    python -m sb3_diffrep.zoo train --algo diffrep_sac --env Pendulum-v1 -f logs
    python -m sb3_diffrep.zoo enjoy --algo diffrep_sac --env Pendulum-v1 -f logs --no-render
    diffrep-zoo record_video --algo diffrep_sac --env Pendulum-v1 -f logs -n 200
"""

from __future__ import annotations

import runpy
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

import rl_zoo3
import rl_zoo3.enjoy
import rl_zoo3.train
from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER, convert_offpolicy_params, sample_sac_params

from sb3_diffrep.diffrep_sac import DiffRepSAC

ALGO_NAME = "diffrep_sac"
CONFIG_NAME = f"{ALGO_NAME}.yml"


def shipped_config_path() -> Path:
    """
    :return: Path of the shipped ``diffrep_sac.yml``: inside the installed package (wheel), or the top-level
        ``zoo_hyperparams/`` folder of a source checkout (editable install)
    """
    here = Path(__file__).resolve().parent
    for candidate in (here / "zoo_hyperparams" / CONFIG_NAME, here.parent / "zoo_hyperparams" / CONFIG_NAME):
        if candidate.is_file():
            return candidate
    raise FileNotFoundError(
        f"{CONFIG_NAME} not found next to the sb3_diffrep package nor in the source checkout ({here.parent})"
    )


def register() -> None:
    """Register DiffRepSAC in rl_zoo3's algorithm, sampler and converter tables (idempotent)."""
    rl_zoo3.ALGOS[ALGO_NAME] = DiffRepSAC
    HYPERPARAMS_SAMPLER.setdefault(ALGO_NAME, sample_sac_params)
    HYPERPARAMS_CONVERTER.setdefault(ALGO_NAME, convert_offpolicy_params)


def _algo_of(args: Sequence[str]) -> str | None:
    for i, arg in enumerate(args):
        if arg == "--algo" and i + 1 < len(args):
            return args[i + 1]
        if arg.startswith("--algo="):
            return arg.split("=", 1)[1]
    return None


def with_default_config(args: Sequence[str]) -> list[str]:
    """
    :param args: ``train`` arguments
    :return: The arguments, plus ``--conf-file <shipped yml>`` when ``--algo diffrep_sac`` comes without a config
    """
    args = list(args)
    has_config = any(arg in ("-conf", "--conf-file") or arg.startswith("--conf-file=") for arg in args)
    if _algo_of(args) == ALGO_NAME and not has_config:
        args += ["--conf-file", str(shipped_config_path())]
    return args


def _run_function(function: Callable[[], None], prog: str, args: list[str]) -> None:
    saved = sys.argv
    sys.argv = [prog, *args]
    try:
        function()
    finally:
        sys.argv = saved


def _run_module(module: str, args: list[str]) -> None:
    saved = sys.argv
    sys.argv = [module, *args]
    try:
        runpy.run_module(module, run_name="__main__", alter_sys=True)
    finally:
        sys.argv = saved


#: Sub-commands: the zoo's ``train``/``enjoy`` functions, and the zoo scripts that only have a ``__main__`` block.
COMMANDS: dict[str, str] = {
    "train": "rl_zoo3.train",
    "enjoy": "rl_zoo3.enjoy",
    "record_video": "rl_zoo3.record_video",
    "push_to_hub": "rl_zoo3.push_to_hub",
    "plot_train": "rl_zoo3.plots.plot_train",
    "all_plots": "rl_zoo3.plots.all_plots",
    "plot_from_file": "rl_zoo3.plots.plot_from_file",
}


def main(argv: Sequence[str] | None = None) -> None:
    """
    ``python -m sb3_diffrep.zoo <command> [zoo flags...]``

    :param argv: Command line without the program name (default: ``sys.argv[1:]``)
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in COMMANDS:
        known = ", ".join(COMMANDS)
        message = f"usage: python -m sb3_diffrep.zoo <command> [zoo flags...]\ncommands: {known}"
        if argv and argv[0] not in ("-h", "--help"):
            raise SystemExit(f"Unknown command {argv[0]!r}.\n{message}")
        print(message)
        return
    command, args = argv[0], argv[1:]
    register()
    if command == "train":
        _run_function(rl_zoo3.train.train, "train", with_default_config(args))
    elif command == "enjoy":
        _run_function(rl_zoo3.enjoy.enjoy, "enjoy", args)
    else:
        _run_module(COMMANDS[command], args)


if __name__ == "__main__":
    main()
