"""
rl-baselines3-zoo entry point that knows ``diffrep_sac``, ``diffrep_crossq`` and ``diffrep_td3``.

rl_zoo3 2.9 has no plugin mechanism: ``--algo`` choices are read from ``rl_zoo3.ALGOS`` when the parser is built,
and the default hyperparameter file is looked up inside the rl_zoo3 package. This module registers DiffRepSAC,
DiffRepCrossQ and DiffRepTD3 in the zoo's tables (the mechanism the zoo documents for SBX), points ``train`` at our shipped
``sb3_diffrep/zoo_hyperparams/<algo>.yml`` when no ``-conf/--conf-file`` is given, then hands over to the zoo
unchanged. Every zoo flag passes through, and the stock algorithms (sac, tqc, crossq, ...) work the same way.
Hyperparameter optimisation (``-optimize``) has samplers for ``diffrep_sac`` and ``diffrep_td3`` (rl_zoo3's SAC and TD3
search spaces plus the Diff-SR settings); none for ``diffrep_crossq`` (rl_zoo3 has none for CrossQ).

Usage::

    python -m sb3_diffrep.zoo train --algo diffrep_sac --env Pendulum-v1 -f logs
    python -m sb3_diffrep.zoo train --algo diffrep_crossq --env Pendulum-v1 -f logs
    python -m sb3_diffrep.zoo train --algo diffrep_td3 --env Pendulum-v1 -f logs
    python -m sb3_diffrep.zoo enjoy --algo diffrep_sac --env Pendulum-v1 -f logs --no-render
    diffrep-zoo record_video --algo diffrep_sac --env Pendulum-v1 -f logs -n 200
"""

from __future__ import annotations

import argparse
import contextlib
import contextvars
import os
import runpy
import sys
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import optuna
import rl_zoo3
import rl_zoo3.callbacks
import rl_zoo3.enjoy
import rl_zoo3.train
from rl_zoo3.exp_manager import ExperimentManager
from rl_zoo3.hyperparams_opt import (
    HYPERPARAMS_CONVERTER,
    HYPERPARAMS_SAMPLER,
    convert_offpolicy_params,
    sample_sac_params,
    sample_td3_params,
)

from sb3_diffrep.envs import register_robotics_envs  # importing it registers SlimHumanoid-v5 and the POMDP ids
from sb3_diffrep.common.noise_schedules import NOISE_SCHEDULES
from sb3_diffrep.common.settings import upgrade_setting_names
from sb3_diffrep.registry import DIFFREP_ALGORITHMS as ALGORITHMS

ALGO_NAME = "diffrep_sac"
CONFIG_NAME = f"{ALGO_NAME}.yml"


def shipped_config_path(algo: str = ALGO_NAME) -> Path:
    """
    :param algo: One of :data:`ALGORITHMS`
    :return: Path of the shipped ``<algo>.yml``, ``sb3_diffrep/zoo_hyperparams/<algo>.yml`` (package data: the same
        path in a source checkout and in an installed wheel)
    """
    if algo not in ALGORITHMS:
        raise ValueError(f"No shipped zoo hyperparameters for algo {algo!r}: expected one of {list(ALGORITHMS)}")
    path = Path(__file__).resolve().parent / "zoo_hyperparams" / f"{algo}.yml"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: the shipped hyperparameters of {algo} are missing from the installed package")
    return path


#: Names of the Diff-SR parameters the sampler adds to SAC's (as stored in the optuna trial).
DIFFREP_TRIAL_PARAMS = ("psi_dim_pow", "representation_updates", "representation_lr", "noise_schedule")

# policy_kwargs of the YAML entry being tuned, set by DiffRepExperimentManager.objective for the sampler of the
# same trial (a context variable: optuna's --n-jobs threads each run their own objective).
_yaml_policy_kwargs: contextvars.ContextVar[dict[str, Any] | None] = contextvars.ContextVar("yaml_policy_kwargs", default=None)


def convert_diffrep_sac_params(params: dict[str, Any]) -> dict[str, Any]:
    """
    Turn an optuna trial's raw parameters into DiffRepSAC keyword arguments (also used by ``--trial-id``).

    The SAC part is converted by the zoo's ``convert_offpolicy_params``; the Diff-SR part sets ``representation_updates``,
    ``representation_lr``, ``noise_schedule`` (with its reference level count) and ``policy_kwargs["psi_dim"]``.

    :param params: ``trial.params``
    :return: Constructor keyword arguments
    """
    params = upgrade_setting_names(params, warn=False)  # a trial of a study made by 0.2 (feature_updates)
    sac_params = {key: value for key, value in params.items() if key not in DIFFREP_TRIAL_PARAMS}
    hyperparams = convert_offpolicy_params(sac_params)
    settings, policy_kwargs = _diffrep_settings(params)
    hyperparams.update(settings)
    hyperparams["policy_kwargs"].update(policy_kwargs)
    return hyperparams


def _suggest_diffrep_settings(trial: optuna.Trial) -> None:
    """Suggest the Diff-SR part of the search space (:data:`DIFFREP_TRIAL_PARAMS`)."""
    trial.suggest_int("psi_dim_pow", 5, 9)  # psi_dim 32 .. 512
    trial.suggest_int("representation_updates", 1, 4)
    trial.suggest_float("representation_lr", 1e-4, 1e-2, log=True)
    trial.suggest_categorical("noise_schedule", list(NOISE_SCHEDULES))


def _diffrep_settings(params: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """
    :param params: ``trial.params``
    :return: The Diff-SR constructor arguments and ``policy_kwargs`` entries of the trial's parameters:
        ``representation_updates``, ``representation_lr``, ``noise_schedule`` (with its reference level count) and ``psi_dim``
    """
    params = upgrade_setting_names(params, warn=False)  # a study made by 0.2 (feature_updates)
    settings: dict[str, Any] = {key: params[key] for key in ("representation_updates", "representation_lr") if key in params}
    if "noise_schedule" in params:
        settings["noise_schedule"] = params["noise_schedule"]
        settings["n_noise_levels"] = 1000 if params["noise_schedule"] in ("beta_cdf", "linear") else 50
    policy_kwargs = {"psi_dim": 2 ** params["psi_dim_pow"]} if "psi_dim_pow" in params else {}
    return settings, policy_kwargs


def sample_diffrep_sac_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """
    Optuna sampler for DiffRepSAC: the zoo's SAC search space plus the Diff-SR settings. The sampled
    ``policy_kwargs`` are merged over the YAML entry's ``policy_kwargs`` (the stock SAC sampler replaces them).

    :param trial: The optuna trial
    :param n_actions: Action dimension
    :param n_envs: Number of envs
    :param additional_args: The zoo's extra sampler arguments (HER settings)
    :return: Constructor keyword arguments
    """
    sac_hyperparams = sample_sac_params(trial, n_actions, n_envs, additional_args)  # suggests SAC's parameters
    _suggest_diffrep_settings(trial)
    hyperparams = convert_diffrep_sac_params(trial.params)
    for key in ("n_sampled_goal", "goal_selection_strategy"):  # HER's, already in replay_buffer_kwargs
        hyperparams.pop(key, None)
    if "replay_buffer_kwargs" in sac_hyperparams:
        hyperparams["replay_buffer_kwargs"] = sac_hyperparams["replay_buffer_kwargs"]
    hyperparams["policy_kwargs"] = {**(_yaml_policy_kwargs.get() or {}), **hyperparams["policy_kwargs"]}
    return hyperparams


def sample_diffrep_td3_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """
    Optuna sampler for DiffRepTD3: the zoo's TD3 search space (its exploration noise included) plus the Diff-SR
    settings of :func:`sample_diffrep_sac_params`, with the YAML entry's ``policy_kwargs`` kept under the sampled ones.

    :param trial: The optuna trial
    :param n_actions: Action dimension
    :param n_envs: Number of envs
    :param additional_args: The zoo's extra sampler arguments
    :return: Constructor keyword arguments
    """
    hyperparams = sample_td3_params(trial, n_actions, n_envs, additional_args)
    _suggest_diffrep_settings(trial)
    settings, policy_kwargs = _diffrep_settings(trial.params)
    hyperparams.update(settings)
    hyperparams["policy_kwargs"] = {**(_yaml_policy_kwargs.get() or {}), **hyperparams["policy_kwargs"], **policy_kwargs}
    return hyperparams


def convert_diffrep_td3_params(params: dict[str, Any]) -> dict[str, Any]:
    """
    Turn a DiffRepTD3 trial's raw parameters into the hyperparameters ``--trial-id`` applies: those of
    :func:`convert_diffrep_sac_params`, with TD3's exploration noise as the zoo's ``noise_type`` / ``noise_std`` keys
    (which the zoo turns into ``action_noise``), or none of them when the trial sampled no noise.

    :param params: ``trial.params``
    :return: Hyperparameters, as a YAML entry gives them
    """
    hyperparams = convert_diffrep_sac_params(params)
    if hyperparams.get("noise_type") is None:
        hyperparams.pop("noise_type", None)
        hyperparams.pop("noise_std", None)
    return hyperparams


class ParallelTrainCallback(rl_zoo3.callbacks.ParallelTrainCallback):
    """
    rl_zoo3's ``ParallelTrainCallback`` (gradient steps in a second thread while the first collects) for any SB3
    off-policy algorithm. rl_zoo3 2.9 reloads the model as SAC or TQC, chosen by ``isinstance``: a DiffRepSAC came
    back as a plain SAC ("Key representation.optimizer is an invalid object name") and other algorithms were refused.
    Here the zoo's own code runs with the model's class in the place of ``SAC``. The zoo entry point uses it wherever
    an entry or ``-params`` names ``rl_zoo3.callbacks.ParallelTrainCallback``.
    """

    @contextlib.contextmanager
    def _for_this_algorithm(self) -> Iterator[None]:
        saved = rl_zoo3.callbacks.SAC
        rl_zoo3.callbacks.SAC = type(self.model)  # type: ignore[misc,assignment]
        try:
            yield
        finally:
            rl_zoo3.callbacks.SAC = saved  # type: ignore[misc]

    def _init_callback(self) -> None:
        with self._for_this_algorithm():
            super()._init_callback()

    def _on_rollout_end(self) -> None:
        with self._for_this_algorithm():
            super()._on_rollout_end()


#: Environment variables of the optuna RDB storage that ``-optimize --storage <database URL>`` gets (see
#: :func:`heartbeat_storage`), with their defaults: seconds between a running trial's heartbeats, seconds without one
#: after which another worker marks the trial failed, and how often a failed trial is tried again.
STORAGE_ENVIRONMENT = {
    "SB3_DIFFREP_OPTUNA_HEARTBEAT": 60,
    "SB3_DIFFREP_OPTUNA_GRACE": 120,
    "SB3_DIFFREP_OPTUNA_RETRIES": 3,
}


def heartbeat_storage(storage: Any) -> Any:
    """
    A database storage with a heartbeat, for ``-optimize`` with several workers on one study: a trial whose worker
    died (killed, node lost) stops beating; after the grace period the next worker to start a trial marks it failed
    and ``RetryFailedTrialCallback`` queues it again (same parameters), instead of leaving it RUNNING forever (which
    the zoo's ``--max-total-trials`` counts as done). The intervals and the retry count are read from
    :data:`STORAGE_ENVIRONMENT`.

    :param storage: What the zoo passes to ``optuna.create_study``
    :return: An ``optuna.storages.RDBStorage`` with the heartbeat for a database URL (``postgresql://``,
        ``mysql://``, ``sqlite://``); anything else unchanged (a journal file's storage, ``None``)
    """
    if not isinstance(storage, str) or "://" not in storage:
        return storage
    values = {}
    for name, default in STORAGE_ENVIRONMENT.items():
        text = os.environ.get(name, str(default))
        if not text.isdigit() or (int(text) == 0 and name != "SB3_DIFFREP_OPTUNA_RETRIES"):
            raise ValueError(f"{name} must be a whole number of seconds > 0 (retries: >= 0), got {text!r}")
        values[name] = int(text)
    if values["SB3_DIFFREP_OPTUNA_GRACE"] <= values["SB3_DIFFREP_OPTUNA_HEARTBEAT"]:
        raise ValueError(
            f"SB3_DIFFREP_OPTUNA_GRACE ({values['SB3_DIFFREP_OPTUNA_GRACE']} s) must be longer than "
            f"SB3_DIFFREP_OPTUNA_HEARTBEAT ({values['SB3_DIFFREP_OPTUNA_HEARTBEAT']} s): a live trial would be failed"
        )
    return optuna.storages.RDBStorage(
        storage,
        heartbeat_interval=values["SB3_DIFFREP_OPTUNA_HEARTBEAT"],
        grace_period=values["SB3_DIFFREP_OPTUNA_GRACE"],
        failed_trial_callback=optuna.storages.RetryFailedTrialCallback(max_retry=values["SB3_DIFFREP_OPTUNA_RETRIES"]),
    )


@contextlib.contextmanager
def _study_storage_with_heartbeat() -> Iterator[None]:
    """Inside the block, ``optuna.create_study`` (as rl_zoo3 calls it) gets :func:`heartbeat_storage`'s storage."""
    create_study = optuna.create_study

    def create(*args: Any, storage: Any = None, **kwargs: Any) -> optuna.Study:
        beating = heartbeat_storage(storage)
        study = create_study(*args, storage=beating, **kwargs)
        if beating is not storage:  # a database storage with a heartbeat
            # Before the zoo counts the study's trials: a dead worker's trial is not counted as running.
            optuna.storages.fail_stale_trials(study)
        return study

    optuna.create_study = create  # type: ignore[assignment]
    try:
        yield
    finally:
        optuna.create_study = create_study


class DiffRepExperimentManager(ExperimentManager):
    """
    The zoo's ExperimentManager, telling the DiffRepSAC sampler which ``policy_kwargs`` the YAML entry has, and
    evaluating on the YAML entry's ``env_kwargs`` when no ``--eval-env-kwargs`` are given (rl_zoo3 2.9 binds the eval
    env's kwargs before it reads the entry, so e.g. the 27-dim ``Ant-v5`` entry was evaluated on the 105-dim Ant), and
    running rl_zoo3's ``ParallelTrainCallback`` as :class:`ParallelTrainCallback`, which reloads any algorithm. With
    ``-optimize --storage <database URL>``, the study's storage has a heartbeat (:func:`heartbeat_storage`), and
    each trial records the worker that ran it (user attributes ``worker_host`` and ``worker_pid``).
    """

    def objective(self, trial: optuna.Trial) -> float:
        if self.algo in HYPERPARAMS_SAMPLER and self.algo in ALGORITHMS:  # our samplers merge the YAML's policy_kwargs
            _yaml_policy_kwargs.set(dict(self._hyperparams.get("policy_kwargs") or {}))
        trial.set_user_attr("worker_host", os.uname().nodename)
        trial.set_user_attr("worker_pid", os.getpid())
        return super().objective(trial)

    def hyperparameters_optimization(self) -> None:
        with _study_storage_with_heartbeat():
            super().hyperparameters_optimization()

    def _preprocess_hyperparams(self, hyperparams: dict[str, Any]) -> tuple[dict[str, Any], Any, Any, Any]:
        processed = super()._preprocess_hyperparams(hyperparams)
        if self._eval_env_kwargs_args is None:
            self.eval_env_kwargs = self.env_kwargs
        callbacks = processed[2]
        for i, callback in enumerate(callbacks):
            if type(callback) is rl_zoo3.callbacks.ParallelTrainCallback:
                callbacks[i] = ParallelTrainCallback(callback.gradient_steps, callback.verbose, callback.sleep_time)
        return processed


def register() -> None:
    """
    Register the Diff-SR algorithms (DiffRepSAC, DiffRepCrossQ, DiffRepTD3) in rl_zoo3's algorithm table,
    DiffRepSAC's sampler and converter, and the robotics envs (idempotent).
    """
    register_robotics_envs()
    rl_zoo3.ALGOS.update(ALGORITHMS)
    HYPERPARAMS_SAMPLER[ALGO_NAME] = sample_diffrep_sac_params
    HYPERPARAMS_CONVERTER[ALGO_NAME] = convert_diffrep_sac_params  # type: ignore[assignment]
    HYPERPARAMS_SAMPLER["diffrep_td3"] = sample_diffrep_td3_params
    HYPERPARAMS_CONVERTER["diffrep_td3"] = convert_diffrep_td3_params  # type: ignore[assignment]
    rl_zoo3.train.ExperimentManager = DiffRepExperimentManager  # type: ignore[misc]


def _zoo_option(args: Sequence[str], *names: str) -> str | None:
    """
    :param args: ``train`` arguments
    :param names: The option strings of one of ``rl_zoo3.train``'s options, e.g. ``("-conf", "--conf-file")``
    :return: Its value as the zoo's argparse reads it (``--conf x``, ``--conf-file=x`` and ``-conf=x`` alike), or ``None``
    """
    parser = argparse.ArgumentParser(add_help=False, exit_on_error=False)
    parser.add_argument(*names, dest="value")
    try:
        known, _ = parser.parse_known_args(list(args))
    except argparse.ArgumentError:  # e.g. the option without its value: the zoo's own parser reports it
        return None
    return known.value


def with_default_config(args: Sequence[str]) -> list[str]:
    """
    :param args: ``train`` arguments
    :return: The arguments, plus ``--conf-file <shipped yml>`` when ``--algo`` is a Diff-SR algorithm
        (``diffrep_sac``, ``diffrep_crossq``, ``diffrep_td3``) and comes without a config
    """
    args = list(args)
    algo = _zoo_option(args, "--algo")
    if algo in ALGORITHMS and _zoo_option(args, "-conf", "--conf-file") is None:
        args += ["--conf-file", str(shipped_config_path(algo))]
    return args


@contextlib.contextmanager
def _argv(prog: str, args: list[str]) -> Iterator[None]:
    """Run the zoo's argparse-based entry points on ``args`` (they read ``sys.argv``)."""
    saved = sys.argv
    sys.argv = [prog, *args]
    try:
        yield
    finally:
        sys.argv = saved


def _run_function(function: Callable[[], None], prog: str, args: list[str]) -> None:
    with _argv(prog, args):
        function()


def _run_module(module: str, args: list[str]) -> None:
    with _argv(module, args):
        runpy.run_module(module, run_name="__main__", alter_sys=True)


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


PLOT_COMMANDS = ("plot_train", "all_plots", "plot_from_file")


def _pop_save_option(args: list[str]) -> tuple[list[str], str | None]:
    """Remove our ``--save PATH`` option (plot commands) from the zoo arguments."""
    for i, arg in enumerate(args):
        if arg == "--save":
            if i + 1 >= len(args):
                raise SystemExit("--save needs a file name (e.g. --save curves.png)")
            return args[:i] + args[i + 2 :], args[i + 1]
        if arg.startswith("--save="):
            return args[:i] + args[i + 1 :], arg.split("=", 1)[1]
    return args, None


def _run_plot(module: str, args: list[str]) -> None:
    """
    Run a zoo plot script; with ``--save out.png``, render off-screen and write every figure it made
    (``out.png``, ``out_1.png``, ...) instead of showing them.
    """
    args, save_path = _pop_save_option(args)
    if save_path is None:
        _run_module(module, args)
        return
    import matplotlib

    matplotlib.use("Agg", force=True)
    from matplotlib import pyplot as plt

    plt.close("all")
    _run_module(module, args)
    numbers = plt.get_fignums()
    if not numbers:
        raise SystemExit(f"{module} produced no figure: nothing saved to {save_path}")
    target = Path(save_path)
    for i, number in enumerate(numbers):
        path = target if i == 0 else target.with_name(f"{target.stem}_{i}{target.suffix}")
        plt.figure(number).savefig(path, bbox_inches="tight")
        print(f"Saved {path}")
    plt.close("all")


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
        algo = _zoo_option(args, "--algo")
        if algo not in HYPERPARAMS_SAMPLER and any(arg in ("-optimize", "--optimize-hyperparameters") for arg in args):
            raise SystemExit(f"-optimize: no hyperparameter sampler for --algo {algo} (rl_zoo3 has none for CrossQ either)")
        _run_function(rl_zoo3.train.train, "train", with_default_config(args))
    elif command == "enjoy":
        _run_function(rl_zoo3.enjoy.enjoy, "enjoy", args)
    elif command in PLOT_COMMANDS:
        _run_plot(COMMANDS[command], args)
    else:
        _run_module(COMMANDS[command], args)


if __name__ == "__main__":
    main()
