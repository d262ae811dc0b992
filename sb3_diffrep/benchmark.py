"""
Side-by-side benchmark of DiffRepSAC against SB3 SAC, TQC and CrossQ.

Every algorithm runs under the same protocol: a separate evaluation env (seeded apart from the training env),
deterministic evaluation episodes every ``--eval-freq`` env steps, the same seeds and the same env kwargs.
DiffRepSAC takes its shipped zoo entry (``zoo_hyperparams/diffrep_sac.yml``); the baselines take rl_zoo3's own
entry for the task (its ``-v4`` entry for a MuJoCo ``-v5`` task, since the zoo ships no v5 keys, else ``default``).

    python -m sb3_diffrep.benchmark --algos diffrep_sac sac --envs Pendulum-v1 --steps 5000 --seeds 3 --out bench
    python -m sb3_diffrep.benchmark --profile quick --out bench          # about an hour on a 2-core CPU
    python -m sb3_diffrep.benchmark --profile paper --out bench_paper    # the paper's protocol, for GPUs/clusters
    python -m sb3_diffrep.benchmark --throughput --envs HalfCheetah-v5 --steps 300

Outputs under ``--out``: ``runs/<env>/<algo>/seed<k>.csv`` (step, eval return mean/std, wall time, env steps/s,
peak memory), ``curves_<env>.png`` (mean ± std over seeds) and ``summary.md``: final return mean ± std, the
interquartile mean with a 95% stratified-bootstrap CI (when >= 3 seeds), the paper's statistic (per seed, the mean
of the evaluations in the last ``--window`` env steps; then mean ± std over seeds) and throughput ratios to SAC.
Runs that finished are skipped when the command is run again; a run that was interrupted restarts from scratch.
For short budgets the warm-up (``learning_starts``) of every algorithm is capped at a quarter of the run.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import resource
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
import yaml
from sb3_contrib import TQC, CrossQ
from stable_baselines3 import SAC
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecFrameStack
from torch import nn

from sb3_diffrep.diffrep_sac import DiffRepSAC
from sb3_diffrep.envs import base_env_id
from sb3_diffrep.zoo import shipped_config_path

ALGORITHMS: dict[str, type[OffPolicyAlgorithm]] = {"diffrep_sac": DiffRepSAC, "sac": SAC, "tqc": TQC, "crossq": CrossQ}
CSV_FIELDS = ["step", "eval_return_mean", "eval_return_std", "wall_time_s", "env_steps_per_s", "peak_memory_mb"]
# Zoo-only YAML keys: not constructor arguments.
_ZOO_KEYS = {"n_timesteps", "n_envs", "policy", "env_kwargs", "frame_stack"}
_UNSUPPORTED_ZOO_KEYS = {"normalize", "env_wrapper", "vec_env_wrapper", "callback", "noise_type", "noise_std"}


@dataclasses.dataclass
class Profile:
    """A named benchmark configuration: env → env steps, seeds, evaluation settings."""

    envs: dict[str, int]
    seeds: int
    eval_freq: int
    eval_episodes: int
    window: int
    algos: tuple[str, ...] = ("diffrep_sac", "sac", "tqc", "crossq")


#: Seeds and evaluation of the CPU-sized profiles.
_SHORT_PROFILE: dict[str, Any] = dict(seeds=3, eval_freq=2000, eval_episodes=5, window=4000, algos=("diffrep_sac", "sac"))

PROFILES: dict[str, Profile] = {
    # Sized for a 2-core CPU (about an hour for diffrep_sac and sac; tqc/crossq add to it).
    "quick": Profile(
        envs={"Pendulum-v1": 8000, "InvertedPendulum-v5": 10_000, "Reacher-v5": 10_000, "HalfCheetah-v5": 20_000},
        **_SHORT_PROFILE,
    ),
    # State-based POMDPs: velocities hidden, the last 3 observations stacked (zoo_hyperparams, *-MaskedVel-v5).
    "pomdp": Profile(envs={"HalfCheetah-MaskedVel-v5": 20_000, "Hopper-MaskedVel-v5": 20_000}, **_SHORT_PROFILE),
    # The paper's protocol on the Gymnasium v5 versions of its MBBL tasks (README, "With the RL zoo").
    "paper": Profile(
        envs={
            env: 200_000
            for env in ["HalfCheetah-v5", "Reacher-v5", "Humanoid-v5", "SlimHumanoid-v5", "Ant-v5", "Hopper-v5", "Walker2d-v5"]
        },
        seeds=4,
        eval_freq=5000,
        eval_episodes=10,
        window=10_000,
    ),
}


def zoo_entry(algo: str, env_id: str) -> dict[str, Any]:
    """
    The hyperparameters an algorithm takes for a task: our shipped YAML for ``diffrep_sac``, rl_zoo3's YAML
    (the ``-v4`` entry for a ``-v5`` id, then ``default``) for the baselines.

    :param algo: Algorithm name
    :param env_id: Gymnasium id
    :return: The YAML entry (not preprocessed)
    """
    if algo == "diffrep_sac":
        path = shipped_config_path()
    else:
        import rl_zoo3

        path = Path(rl_zoo3.__file__).parent / "hyperparams" / f"{algo}.yml"
    entries = yaml.safe_load(path.read_text())
    base_id = base_env_id(env_id)  # a -MaskedVel-v5 POMDP takes its task's hyperparameters
    for key in dict.fromkeys((env_id, base_id, base_id.replace("-v5", "-v4"), "default")):
        if key in entries:
            return dict(entries[key])
    raise ValueError(f"No entry for {env_id} (nor a default) in {path}")


def evaluate_kwargs(text: str) -> dict[str, Any]:
    """
    :param text: A Python expression for a dict of keyword arguments, as in the zoo YAML (``"dict(net_arch=[64])"``);
        ``dict``, ``nn`` (``torch.nn``) and ``th`` (``torch``) are in scope
    :return: The dict
    """
    return eval(text, {"dict": dict, "nn": nn, "th": th})


def constructor_kwargs(entry: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """
    Turn a zoo entry into constructor keyword arguments and env kwargs.

    :param entry: A YAML entry
    :return: ``(kwargs, env_kwargs)``; ``env_kwargs`` also holds ``frame_stack`` when the entry stacks frames
    """
    unsupported = _UNSUPPORTED_ZOO_KEYS & entry.keys()
    if unsupported:
        raise ValueError(f"The benchmark does not handle the zoo keys {sorted(unsupported)}")
    kwargs = {key: value for key, value in entry.items() if key not in _ZOO_KEYS}
    if isinstance(kwargs.get("policy_kwargs"), str):
        kwargs["policy_kwargs"] = evaluate_kwargs(kwargs["policy_kwargs"])
    for key, value in list(kwargs.items()):
        if isinstance(value, str) and value.startswith("lin_"):
            from rl_zoo3.utils import linear_schedule

            kwargs[key] = linear_schedule(float(value[4:]))
    if isinstance(kwargs.get("train_freq"), list):
        kwargs["train_freq"] = tuple(kwargs["train_freq"])
    env_kwargs = dict(entry.get("env_kwargs") or {})
    if entry.get("frame_stack"):
        env_kwargs["frame_stack"] = int(entry["frame_stack"])
    return kwargs, env_kwargs


def make_benchmark_env(env_id: str, env_kwargs: dict[str, Any], seed: int) -> VecEnv:
    """
    :param env_id: Gymnasium id
    :param env_kwargs: ``gym.make`` keyword arguments, plus ``frame_stack`` (``VecFrameStack``) if given
    :param seed: Seed of the env
    :return: A one-env ``VecEnv`` of the ``Monitor``-wrapped env
    """
    make_kwargs = {key: value for key, value in env_kwargs.items() if key != "frame_stack"}

    def make() -> gym.Env:
        return Monitor(gym.make(env_id, **make_kwargs))  # episode statistics for rollout/ep_* and evaluate_policy

    venv: VecEnv = DummyVecEnv([make])
    venv.seed(seed)
    if env_kwargs.get("frame_stack"):
        venv = VecFrameStack(venv, n_stack=env_kwargs["frame_stack"])
    return venv


class _EvalRecorder(BaseCallback):
    """Deterministic evaluation every ``eval_freq`` steps, one CSV row each."""

    def __init__(self, eval_env: VecEnv, eval_freq: int, n_episodes: int, writer: Any, handle: Any) -> None:
        super().__init__()
        self.eval_env, self.eval_freq, self.n_episodes = eval_env, eval_freq, n_episodes
        self.writer, self.handle = writer, handle
        self.train_time = 0.0
        self._last = time.perf_counter()
        self._start = self._last

    def _on_step(self) -> bool:
        if self.num_timesteps % self.eval_freq == 0:
            now = time.perf_counter()
            self.train_time += now - self._last
            returns, _ = evaluate_policy(
                self.model, self.eval_env, self.n_episodes, deterministic=True, return_episode_rewards=True
            )
            peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
            row = [self.num_timesteps, float(np.mean(returns)), float(np.std(returns)), round(now - self._start, 2)]
            row += [round(self.num_timesteps / self.train_time, 2), round(peak, 1)]
            self.writer.writerow(row)
            self.handle.flush()
            self._last = time.perf_counter()
        return True


def merge_kwargs(base: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    """
    :param base: Constructor keyword arguments (from a YAML entry)
    :param overrides: Arguments that replace them; a ``policy_kwargs`` dict is merged key by key
    :return: The merged arguments (the inputs are not modified)
    """
    merged = {**base, **overrides}
    if "policy_kwargs" in overrides:
        merged["policy_kwargs"] = {**(base.get("policy_kwargs") or {}), **overrides["policy_kwargs"]}
    return merged


def run_one(
    algo: str,
    env_id: str,
    seed: int,
    steps: int,
    eval_freq: int,
    eval_episodes: int,
    csv_path: Path,
    overrides: dict[str, Any] | None = None,
) -> None:
    """
    Train one (algorithm, env, seed) and write its evaluation CSV; ``<csv>.done`` marks completion.

    :param algo: Algorithm name
    :param env_id: Gymnasium id
    :param seed: Seed of training (the evaluation env uses ``seed + 10_000``)
    :param steps: Env steps
    :param eval_freq: Env steps between evaluations
    :param eval_episodes: Deterministic episodes per evaluation
    :param csv_path: Output CSV
    :param overrides: Constructor arguments replacing the YAML entry's (see :func:`merge_kwargs`)
    """
    kwargs, _ = constructor_kwargs(zoo_entry(algo, env_id))
    kwargs = merge_kwargs(kwargs, overrides or {})
    _, env_kwargs = constructor_kwargs(zoo_entry("diffrep_sac", env_id))  # one env definition for every algorithm
    # Short budgets: cap the warm-up at a quarter of the run, for every algorithm alike (no cap at the paper's 200K).
    kwargs["learning_starts"] = min(kwargs.get("learning_starts", 100), max(steps // 4, 1))
    kwargs["buffer_size"] = min(kwargs.get("buffer_size", 1_000_000), steps)
    env = make_benchmark_env(env_id, env_kwargs, seed)
    eval_env = make_benchmark_env(env_id, env_kwargs, seed + 10_000)
    model = ALGORITHMS[algo]("MlpPolicy", env, seed=seed, **kwargs)
    csv_path.parent.mkdir(parents=True, exist_ok=True)
    with csv_path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(CSV_FIELDS)
        model.learn(steps, callback=_EvalRecorder(eval_env, eval_freq, eval_episodes, writer, handle))
    csv_path.with_suffix(".done").touch()


def load_runs(out: Path, env_id: str, algo: str) -> list[np.ndarray]:
    """:return: One structured array per finished seed of (env, algo)"""
    folder = out / "runs" / env_id / algo
    return [
        np.genfromtxt(path, delimiter=",", names=True, ndmin=1)
        for path in sorted(folder.glob("seed*.csv"))
        if path.with_suffix(".done").exists()
    ]


def interquartile_mean_ci(values: np.ndarray, seed: int = 0) -> tuple[float, float, float]:
    """
    Interquartile mean of per-seed scores with a 95% percentile-bootstrap confidence interval (rliable's statistic
    for one task; rliable itself does not import with pandas 3, so scipy computes it).

    :param values: One score per seed
    :return: ``(iqm, low, high)``
    """
    from scipy import stats

    def iqm(sample: np.ndarray, axis: int = -1) -> np.ndarray:
        return stats.trim_mean(sample, 0.25, axis=axis)

    result = stats.bootstrap((values,), iqm, n_resamples=2000, confidence_level=0.95, method="percentile", random_state=seed)
    return float(iqm(values)), float(result.confidence_interval.low), float(result.confidence_interval.high)


def summarize(out: Path, envs: list[str], algos: list[str], window: int) -> str:
    """
    Write ``summary.md`` and one ``curves_<env>.png`` per env; return the markdown.

    :param out: Results folder
    :param envs: Gymnasium ids
    :param algos: Run labels to report first; other labels found under ``runs/<env>/`` follow
    :param window: Env steps of the final window of the paper's statistic
    """
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    lines = ["# Benchmark summary", ""]
    for env_id in envs:
        lines += [
            f"## {env_id}",
            "",
            "| algorithm | seeds | final return | IQM [95% CI] | last-window mean | env steps/s | × SAC |",
        ]
        lines.append("|---|---|---|---|---|---|---|")
        speeds: dict[str, float] = {}
        figure, axis = plt.subplots(figsize=(6, 4))
        rows = []
        # Also report runs of other labels found in the same folder (e.g. from an earlier command with --diffrep-name).
        folder = out / "runs" / env_id
        others = (
            sorted(path.name for path in folder.iterdir() if path.is_dir() and path.name not in algos)
            if folder.exists()
            else []
        )
        for algo in [*algos, *others]:
            runs = load_runs(out, env_id, algo)
            if not runs:
                continue
            final = np.array([run["eval_return_mean"][-1] for run in runs])
            windowed = np.array([run["eval_return_mean"][run["step"] > run["step"][-1] - window].mean() for run in runs])
            speeds[algo] = float(np.mean([run["env_steps_per_s"][-1] for run in runs]))
            iqm_text = "–"
            if len(runs) >= 3:
                iqm, low, high = interquartile_mean_ci(final)
                iqm_text = f"{iqm:.1f} [{low:.1f}, {high:.1f}]"
            rows.append((algo, len(runs), final, iqm_text, windowed))
            length = min(len(run) for run in runs)
            steps = runs[0]["step"][:length]
            curves = np.stack([run["eval_return_mean"][:length] for run in runs])
            axis.plot(steps, curves.mean(axis=0), label=algo)
            axis.fill_between(
                steps, curves.mean(axis=0) - curves.std(axis=0), curves.mean(axis=0) + curves.std(axis=0), alpha=0.2
            )
        for algo, n_seeds, final, iqm_text, windowed in rows:
            ratio = f"{speeds[algo] / speeds['sac']:.2f}" if "sac" in speeds else "–"
            lines.append(
                f"| {algo} | {n_seeds} | {final.mean():.1f} ± {final.std():.1f} | {iqm_text} | "
                f"{windowed.mean():.1f} ± {windowed.std():.1f} | {speeds[algo]:.1f} | {ratio} |"
            )
        axis.set(xlabel="env steps", ylabel="evaluation return", title=env_id)
        axis.legend()
        figure.savefig(out / f"curves_{env_id}.png", bbox_inches="tight", dpi=120)
        plt.close(figure)
        lines.append("")
    markdown = "\n".join(lines)
    (out / "summary.md").write_text(markdown)
    return markdown


def throughput(algos: list[str], envs: list[str], steps: int, warmup: int, rounds: int, diffrep_kwargs: dict[str, Any]) -> str:
    """
    Env steps/s of each algorithm (SB3 defaults, one gradient step per env step) in one process: after ``warmup``
    steps, ``steps`` timed steps split into ``rounds`` rounds that alternate between the algorithms.

    :return: A markdown table per env
    """
    lines = [f"torch {th.__version__}, {th.get_num_threads()} threads"]
    for env_id in envs:
        models = {}
        for name in algos:
            kwargs = diffrep_kwargs if name == "diffrep_sac" else {}
            models[name] = ALGORITHMS[name]("MlpPolicy", env_id, learning_starts=100, seed=0, **kwargs)
            models[name].learn(warmup)
        elapsed = dict.fromkeys(algos, 0.0)
        per_round = max(steps // rounds, 1)
        for _ in range(rounds):
            for name, model in models.items():
                start = time.perf_counter()
                model.learn(per_round, reset_num_timesteps=False)
                elapsed[name] += time.perf_counter() - start
        speeds = {name: per_round * rounds / elapsed[name] for name in algos}
        lines += ["", f"{env_id}: {per_round * rounds} timed env steps each, {rounds} alternating rounds", ""]
        lines += ["| algorithm | env steps/s | ratio to SAC |", "|---|---|---|"]
        for name, speed in speeds.items():
            ratio = f"{speed / speeds['sac']:.2f}" if "sac" in speeds else "–"
            lines.append(f"| {name} | {speed:.1f} | {ratio} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--profile", choices=list(PROFILES), help="a preset of envs, steps, seeds and evaluation")
    parser.add_argument("--algos", nargs="+", choices=list(ALGORITHMS))
    parser.add_argument("--envs", nargs="+")
    parser.add_argument("--steps", type=int, help="env steps per run (overrides the profile's per-env budgets)")
    parser.add_argument("--seeds", type=int, help="number of seeds (0 .. K-1)")
    parser.add_argument("--eval-freq", type=int)
    parser.add_argument("--eval-episodes", type=int)
    parser.add_argument("--window", type=int, help="env steps of the final window of the paper's statistic")
    parser.add_argument("--out", default="benchmark_results")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--throughput", action="store_true", help="measure env steps/s side by side instead")
    parser.add_argument("--warmup", type=int, default=300, help="throughput mode: untimed env steps first")
    parser.add_argument("--rounds", type=int, default=3, help="throughput mode: alternating rounds")
    parser.add_argument(
        "--diffrep-kwargs",
        default="dict()",
        help="DiffRepSAC arguments over its YAML entry, e.g. \"dict(variant='neurips2024')\"",
    )
    parser.add_argument(
        "--diffrep-name",
        default="diffrep_sac",
        help="label of the DiffRepSAC runs (results folder, tables, plots); finished runs of a label are not rerun, so "
        "give each --diffrep-kwargs its own label",
    )
    parser.add_argument(
        "--baseline-kwargs",
        default="dict()",
        help="arguments over the baselines' YAML entries, e.g. DiffRepSAC's SAC loop: "
        "\"dict(ent_coef='auto_0.1', target_update_interval=2, learning_starts=25000)\"",
    )
    parser.add_argument("--baseline-suffix", default="", help="appended to the baselines' labels (e.g. _loop2024)")
    args = parser.parse_args(argv)
    if args.threads > 0:
        th.set_num_threads(args.threads)

    if args.throughput:
        print(
            throughput(
                args.algos or list(ALGORITHMS),
                args.envs or ["HalfCheetah-v5"],
                args.steps or 300,
                args.warmup,
                args.rounds,
                evaluate_kwargs(args.diffrep_kwargs),
            )
        )
        return

    profile = (
        PROFILES[args.profile] if args.profile else Profile(envs={}, seeds=3, eval_freq=5000, eval_episodes=10, window=10_000)
    )
    envs = {env: args.steps or profile.envs.get(env, 100_000) for env in (args.envs or list(profile.envs))}
    if not envs:
        parser.error("give --envs or --profile")
    algos = args.algos or list(profile.algos)
    labels = {args.diffrep_name if algo == "diffrep_sac" else algo + args.baseline_suffix: algo for algo in algos}
    if len(labels) < len(algos):
        parser.error(f"--diffrep-name {args.diffrep_name!r} is also the label of a baseline")
    overrides = {"diffrep_sac": evaluate_kwargs(args.diffrep_kwargs)}
    baseline_overrides = evaluate_kwargs(args.baseline_kwargs)
    seeds = range(args.seeds if args.seeds is not None else profile.seeds)
    eval_freq = args.eval_freq or profile.eval_freq
    out = Path(args.out)
    tasks = [(env, label, seed) for env in envs for label in labels for seed in seeds]
    from tqdm.rich import tqdm

    with tqdm(total=len(tasks), desc="runs") as progress:
        for env_id, label, seed in tasks:
            csv_path = out / "runs" / env_id / label / f"seed{seed}.csv"
            if not csv_path.with_suffix(".done").exists():  # finished runs are skipped; partial ones start over
                algo = labels[label]
                run_one(
                    algo,
                    env_id,
                    seed,
                    envs[env_id],
                    eval_freq,
                    args.eval_episodes or profile.eval_episodes,
                    csv_path,
                    overrides=overrides.get(algo, baseline_overrides),
                )
            progress.update(1)
    print(summarize(out, list(envs), list(labels), args.window or profile.window))


if __name__ == "__main__":
    main()
