"""One run of a spec: build, train, evaluate, checkpoint, records on disk (:func:`run_one`)."""

from __future__ import annotations

import shutil

from filelock import FileLock, Timeout

from sb3_diffrep.benchmark.records import EvalRecorder, RunRecord
from sb3_diffrep.benchmark.resume import RunCheckpointCallback, latest_run_checkpoint
from sb3_diffrep.benchmark.spec import RunSpec, prepare_run


class RunLockedError(RuntimeError):
    """Another process is running the same run (its lock is held)."""


class RunFinishedError(RunLockedError):
    """The run finished in another process after this command had listed it as to run."""


def run_one(spec: RunSpec) -> int:
    """
    Train one run and write its CSV and ``seed<k>.json``; ``seed<k>.done`` marks it finished, at its budget. A run that
    a callback stopped before its budget (e.g. ``StopTrainingOnMaxEpisodes`` in the entry's ``callback``) is not
    finished: ``seed<k>.stopped`` marks it, its JSON says at which step (``stopped_early_at``), and the summary lists it
    apart instead of cutting the other seeds' curves to its length; it is not run again. A run with a checkpoint
    in its checkpoint folder continues from it (:mod:`~sb3_diffrep.benchmark.resume`) and writes the evaluations of an
    uninterrupted run; with ``spec.checkpoint_freq > 0`` it checkpoints every ``checkpoint_freq`` env steps. The
    checkpoint folder is deleted when the run finishes. The run holds a lock (``<checkpoint folder>.lock``, with
    ``filelock``; the OS releases it when the process dies) for as long as it runs.

    :param spec: The run
    :return: The env step it reached (``spec.steps`` or more if finished, fewer if stopped early)
    :raises RunLockedError: If another process is running it
    :raises RunFinishedError: If it finished in another process before this one could take the lock (its results are
        left as they are)
    :raises RuntimeError: If its settings here differ from those of its spec (the folder would not name them)
    """
    lock_path = spec.checkpoint_dir.with_suffix(".lock")
    lock_path.parent.mkdir(parents=True, exist_ok=True)
    try:
        lock = FileLock(lock_path, timeout=0)
        lock.acquire()
    except Timeout as error:
        raise RunLockedError(f"{spec}: being run by another process ({lock_path})") from error
    try:
        if spec.done or spec.stopped:
            raise RunFinishedError(f"{spec}: finished by another process")
        return _train(spec)
    finally:
        lock.release()


def _train(spec: RunSpec) -> int:
    prepared = prepare_run(spec.label, spec.env_id, spec.seed, spec.steps)
    if prepared.settings() != spec.settings:
        prepared.close()
        raise RuntimeError(f"{spec}: its settings here differ from its spec's (made by other code?)")
    saved = latest_run_checkpoint(spec.checkpoint_dir)
    model = saved.restore(prepared.env, prepared.eval_env, spec.device) if saved else prepared.new_model(spec.device)
    if model.num_timesteps > spec.steps:
        raise ValueError(f"The checkpoint {saved.path if saved else ''} is at step {model.num_timesteps} > {spec.steps}")
    recorder = EvalRecorder(
        prepared.eval_env,
        spec.eval_freq,
        spec.eval_episodes,
        spec.csv_path,
        spec.steps,
        saved.extras["recorder"] if saved else None,
    )
    record = RunRecord(spec.csv_path.with_suffix(".json"), spec.record(), saved.extras.get("sessions") if saved else None)
    record.start(model.num_timesteps)
    callbacks = [recorder, *prepared.entry.callbacks]
    if spec.checkpoint_freq > 0:
        callbacks.append(RunCheckpointCallback(spec.checkpoint_dir, spec.checkpoint_freq, recorder, record.sessions))
    try:
        model.learn(spec.steps - model.num_timesteps, callback=callbacks, reset_num_timesteps=saved is None)
    finally:
        recorder.close()
    reached = model.num_timesteps
    if reached >= spec.steps:
        spec.csv_path.with_suffix(".done").touch()
        record.finish()
    else:  # a callback returned False: the run ends here, short of its budget
        record.stop_early(reached)
        spec.csv_path.with_suffix(".stopped").touch()
    shutil.rmtree(spec.checkpoint_dir, ignore_errors=True)
    return reached
