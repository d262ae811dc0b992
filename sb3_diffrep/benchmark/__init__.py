"""
Campaigns of the Diff-SR algorithms against SB3 and sb3-contrib baselines (``python -m sb3_diffrep.benchmark --help``).

A run's way through the package: a campaign (:mod:`~sb3_diffrep.benchmark.profiles`, options of
:mod:`~sb3_diffrep.benchmark.cli`) → run specs (:mod:`~sb3_diffrep.benchmark.spec`: zoo entry by
:mod:`~sb3_diffrep.benchmark.config`, settings, digest) → an executor (:mod:`~sb3_diffrep.benchmark.executors`: this
process, a process pool, dask.distributed) → one run (:mod:`~sb3_diffrep.benchmark.runner`: build, train, evaluate,
checkpoint, resume) → records on disk (:mod:`~sb3_diffrep.benchmark.records`) → the summary
(:mod:`~sb3_diffrep.benchmark.summary`, :mod:`~sb3_diffrep.benchmark.stats`) and the overview's figures and tables
(:mod:`~sb3_diffrep.benchmark.report`).
(Env steps/s side by side: :mod:`sb3_diffrep.throughput`.)
"""

from sb3_diffrep.benchmark.algorithms import RunIntervalSAC
from sb3_diffrep.benchmark.cli import main
from sb3_diffrep.benchmark.config import evaluate_kwargs, merge_kwargs, zoo_entry
from sb3_diffrep.benchmark.profiles import PROFILES, Label, Profile
from sb3_diffrep.benchmark.records import CSV_FIELDS, load_results
from sb3_diffrep.benchmark.runner import run_one
from sb3_diffrep.benchmark.spec import RunSpec, prepare_run, run_digest
from sb3_diffrep.benchmark.stats import interquartile_mean_ci
from sb3_diffrep.benchmark.summary import summarize
from sb3_diffrep.registry import ALGORITHMS

__all__ = [
    "ALGORITHMS",
    "CSV_FIELDS",
    "PROFILES",
    "Label",
    "Profile",
    "RunIntervalSAC",
    "RunSpec",
    "evaluate_kwargs",
    "interquartile_mean_ci",
    "load_results",
    "main",
    "merge_kwargs",
    "prepare_run",
    "run_digest",
    "run_one",
    "summarize",
    "zoo_entry",
]
