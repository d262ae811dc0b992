"""
Side-by-side benchmark of DiffRepSAC against SB3 SAC, TQC and CrossQ (``python -m sb3_diffrep.benchmark --help``).

One concern per module:

* :mod:`~sb3_diffrep.benchmark.profiles`: named configurations (labels, tasks, budgets, seeds, evaluation);
* :mod:`~sb3_diffrep.benchmark.algorithms`: the algorithms by name, and the SAC control ``RunIntervalSAC``;
* :mod:`~sb3_diffrep.benchmark.config`: zoo YAML entry → constructor keyword arguments and env settings;
* :mod:`~sb3_diffrep.benchmark.envs`: the training and evaluation envs;
* :mod:`~sb3_diffrep.benchmark.recorder`: the evaluation callback, the run CSV and its reader;
* :mod:`~sb3_diffrep.benchmark.resume`: mid-run checkpoints (model, buffer, RNGs, both envs, the recorder);
* :mod:`~sb3_diffrep.benchmark.runinfo`: each run's ``seed<k>.json`` (commits, versions, settings);
* :mod:`~sb3_diffrep.benchmark.runner`: one (label, env, seed) run, resumed from its checkpoint if it has one;
* :mod:`~sb3_diffrep.benchmark.relabel`: moving a label's runs to another label;
* :mod:`~sb3_diffrep.benchmark.scheduler`: the runs of a command, in this process or ``--jobs`` worker processes;
* :mod:`~sb3_diffrep.benchmark.stats`: statistics over seeds;
* :mod:`~sb3_diffrep.benchmark.summary`: the markdown summary and the plots;
* :mod:`~sb3_diffrep.benchmark.throughput`: env steps/s side by side;
* :mod:`~sb3_diffrep.benchmark.cli`: the command line.
"""

from sb3_diffrep.benchmark.algorithms import RunIntervalSAC
from sb3_diffrep.benchmark.cli import main
from sb3_diffrep.benchmark.config import evaluate_kwargs, merge_kwargs, zoo_entry
from sb3_diffrep.benchmark.profiles import PROFILES, Label, Profile
from sb3_diffrep.benchmark.recorder import CSV_FIELDS, load_runs
from sb3_diffrep.benchmark.runner import run_one
from sb3_diffrep.benchmark.stats import interquartile_mean_ci
from sb3_diffrep.benchmark.summary import summarize
from sb3_diffrep.benchmark.throughput import throughput
from sb3_diffrep.registry import ALGORITHMS

__all__ = [
    "ALGORITHMS",
    "CSV_FIELDS",
    "PROFILES",
    "Label",
    "Profile",
    "RunIntervalSAC",
    "evaluate_kwargs",
    "interquartile_mean_ci",
    "load_runs",
    "main",
    "merge_kwargs",
    "run_one",
    "summarize",
    "throughput",
    "zoo_entry",
]
