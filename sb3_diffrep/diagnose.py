"""
Diagnose a trained Diff-SR model (issue #12) in one command: the one-step model on held-out transitions against the
identity and linear baselines, its open-loop rollouts, and the Q-expressiveness probe; or the FrozenLake table.

    python -m sb3_diffrep.diagnose --model PATH.zip --env ENV_ID --out DIR [--replay-buffer PATH.pkl]
    python -m sb3_diffrep.diagnose --frozenlake --out DIR

Writes ``DIR/summary.md`` and PNGs (``diagnostics_*.png``). The baselines (and the sampler's moment-matched start) need
training transitions: pass the model's saved replay buffer; without one, the buffer is filled with
``--buffer-transitions`` fresh transitions of the stochastic policy (seeds apart from the held-out ones), and the
summary says so. The default sizes suit a 2-core CPU (a few minutes for a default-sized Pendulum model).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from sb3_diffrep.common.algorithm import DiffRepAlgorithm
from sb3_diffrep.registry import DIFFREP_ALGORITHMS

__all__ = ["build_parser", "main", "model_class"]


def model_class(path: str | Path, algo: str = "auto") -> type[DiffRepAlgorithm]:
    """
    :param path: A saved model (``.zip``; the suffix may be left out, as for SB3's ``load``)
    :param algo: A key of :data:`~sb3_diffrep.registry.DIFFREP_ALGORITHMS`, or ``"auto"``: the algorithm whose policy
        class the file's policy is
    :return: The algorithm class that loads ``path``
    :raises ValueError: With ``"auto"``: if ``path`` is missing, is no saved model, or is not a DiffRepSAC,
        DiffRepCrossQ or DiffRepTD3
    """
    import zipfile

    from sb3_diffrep.common.save_util import saved_data, zip_path

    if algo != "auto":
        return DIFFREP_ALGORITHMS[algo]
    path = zip_path(path)
    if not path.is_file():
        raise ValueError(f"--model {path}: no such file")
    try:
        data = saved_data(path)
    except (zipfile.BadZipFile, ImportError, ValueError) as error:
        raise ValueError(f"--model {path}: could not read the saved model's class ({error}); pass --algo") from error
    policy_class = data.get("policy_class")
    if not isinstance(policy_class, type):
        raise ValueError(f"--model {path}: could not read the saved policy class; pass --algo to choose the loader")
    for cls in DIFFREP_ALGORITHMS.values():
        if cls.can_use_policy(policy_class):  # the rule load applies (DiffRepAlgorithm._check_policy)
            return cls
    raise ValueError(
        f"--model {path} is not a saved DiffRepSAC, DiffRepCrossQ or DiffRepTD3 (its policy class is "
        f"{policy_class.__name__}); "
        "pass --algo to choose the loader"
    )


def build_parser() -> argparse.ArgumentParser:
    """:return: The argument parser of the command"""
    parser = argparse.ArgumentParser(prog="python -m sb3_diffrep.diagnose", description=__doc__.strip().splitlines()[0])
    parser.add_argument("--model", type=Path, help="Saved DiffRepSAC, DiffRepCrossQ or DiffRepTD3 (.zip)")
    parser.add_argument(
        "--algo",
        choices=("auto", *DIFFREP_ALGORITHMS),
        default="auto",
        help="Algorithm of --model (auto: read from the file's policy class)",
    )
    parser.add_argument("--env", help="Env id of the held-out rollouts (the model's env)")
    parser.add_argument("--out", type=Path, required=True, help="Output folder")
    parser.add_argument("--replay-buffer", type=Path, default=None, help="The model's saved replay buffer (.pkl)")
    parser.add_argument("--buffer-transitions", type=int, default=5000, help="Fresh transitions if no buffer is given")
    parser.add_argument("--transitions", type=int, default=200, help="Held-out one-step transitions")
    parser.add_argument("--n-samples", type=int, default=32, help="Model samples per (s, a)")
    parser.add_argument("--rollout-steps", type=int, default=20, help="Open-loop steps (0: none)")
    parser.add_argument("--n-rollouts", type=int, default=8, help="Held-out segments rolled out open loop")
    parser.add_argument("--sampler", choices=("langevin", "ancestral"), default="langevin")
    parser.add_argument("--levels", type=int, default=100, help="Noise levels the sampler visits")
    parser.add_argument("--init", choices=("standard", "moment-matched"), default=None, help="Sampler start")
    parser.add_argument("--q-states", type=int, default=50, help="Start pairs of the Q probe (0: skip it)")
    parser.add_argument("--q-rollouts", type=int, default=2, help="Monte-Carlo rollouts per pair and ε")
    parser.add_argument("--q-horizon", type=int, default=100, help="Horizon of the Q probe's rollouts")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--no-progress", action="store_true", help="Hide the progress bars")
    parser.add_argument("--frozenlake", action="store_true", help="Write the FrozenLake table instead")
    parser.add_argument("--fl-seeds", type=int, default=3, help="FrozenLake: ψ training runs")
    parser.add_argument("--fl-train-steps", type=int, default=2000, help="FrozenLake: score-matching steps of ψ")
    parser.add_argument("--fl-feature-dims", type=int, nargs="+", default=[8, 16, 32, 256], help="FrozenLake: m")
    parser.add_argument("--fl-splits", type=int, default=10, help="FrozenLake: held-out splits per fit")
    return parser


def _fill_buffer(model: Any, env: gym.Env, n: int, seed: int) -> None:
    """Add ``n`` transitions of the stochastic policy in ``env`` (resets seeded from ``seed``) to the replay buffer."""
    from tqdm.auto import tqdm

    obs, _ = env.reset(seed=seed)
    episode = 0
    for _ in tqdm(range(n), desc="Filling the replay buffer", disable=n < 1000):
        policy_obs = obs[None] if model._vec_normalize_env is None else model._vec_normalize_env.normalize_obs(obs[None])
        action = model.predict(policy_obs, deterministic=False)[0][0]
        next_obs, reward, terminated, truncated, _ = env.step(action)
        scaled = model.policy.scale_action(action[None])
        model.replay_buffer.add(obs[None], next_obs[None], scaled, np.array([reward]), np.array([terminated]), [{}])
        obs = next_obs
        if terminated or truncated:
            episode += 1
            obs, _ = env.reset(seed=seed + episode)


def _load(args: argparse.Namespace) -> tuple[Any, str]:
    """:return: The model (replay buffer loaded or filled) and a sentence saying where its training transitions are from"""
    from sb3_diffrep.diagnostics.model_quality import check_model_and_env

    if args.model is None or args.env is None:
        raise ValueError("--model and --env are required (or pass --frozenlake)")
    if args.buffer_transitions <= 0 and args.replay_buffer is None:
        raise ValueError(f"--buffer-transitions must be > 0 without --replay-buffer, got {args.buffer_transitions}")
    model = model_class(args.model, args.algo).load(args.model, device=args.device)
    env = gym.make(args.env)
    check_model_and_env(model, env)
    if args.replay_buffer is not None:
        model.load_replay_buffer(args.replay_buffer)
        assert model.replay_buffer is not None
        source = f"the model's replay buffer ({args.replay_buffer}, {model.replay_buffer.size()} transitions)"
    else:
        _fill_buffer(model, env, args.buffer_transitions, args.seed + 1_000_000)
        source = (
            f"no replay buffer given: {args.buffer_transitions} fresh transitions of the stochastic policy "
            "(not the training data)"
        )
    env.close()
    return model, source


def _bars(ax: Any, values: dict[str, np.ndarray] | dict[str, list[float]], labels: Sequence[str], title: str) -> None:
    width = 0.8 / len(values)
    for i, (name, heights) in enumerate(values.items()):
        ax.bar(np.arange(len(labels)) + (i - (len(values) - 1) / 2) * width, heights, width, label=name)
    ax.set_xticks(np.arange(len(labels)), labels)
    ax.set_title(title)
    ax.legend(fontsize=7)


def _plot_model_quality(quality: Any, out: Path, plt: Any) -> list[str]:
    """Scatter of true vs predicted s′ per dimension, R² and coverage bars, open-loop error curves."""
    names = {"model": "Diff-SR (sample mean)", "identity": "s′ = s", "linear": "linear"}
    truth = quality.next_observations
    dims = truth.shape[1]
    fig, axes = plt.subplots(1, dims, figsize=(3 * dims, 3), squeeze=False)
    for i, ax in enumerate(axes[0]):
        ax.scatter(truth[:, i], quality.predictions["linear"][:, i], s=6, c="0.7", label=names["linear"])
        ax.scatter(truth[:, i], quality.predictions["model"][:, i], s=6, label=names["model"])
        low, high = float(truth[:, i].min()), float(truth[:, i].max())
        ax.plot([low, high], [low, high], "k--", lw=0.8)
        ax.set(title=f"s′[{i}]", xlabel="true", ylabel="predicted" if i == 0 else None)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "diagnostics_next_state_scatter.png", dpi=80)
    plt.close(fig)
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 3.5))
    r2 = {names[m]: np.clip(values, -1.0, 1.0) for m, values in quality.r2.items()}
    _bars(left, r2, [f"s′[{i}]" for i in range(dims)], "held-out R² per dimension (clipped at −1)")
    levels = list(quality.coverage["model"])
    coverage = {names[m]: [float(np.mean(c[q])) for q in levels] for m, c in quality.coverage.items()}
    _bars(right, coverage, [f"{q:.0%} interval" for q in levels], "coverage (mean over dims; nominal dotted)")
    for i, q in enumerate(levels):
        right.hlines(q, i - 0.45, i + 0.45, colors="k", linestyles=":")
    fig.tight_layout()
    fig.savefig(out / "diagnostics_scores.png", dpi=80)
    plt.close(fig)
    files = ["diagnostics_next_state_scatter.png", "diagnostics_scores.png"]
    if len(quality.rollout_error["model"]) > 0:
        fig, ax = plt.subplots(figsize=(5, 3.5))
        for method, errors in quality.rollout_error.items():
            ax.plot(np.arange(1, len(errors) + 1), errors, marker=".", label=names[method])
        ax.set(xlabel="open-loop step", ylabel="RMSE / std(s′)", title="open-loop rollout error (logged actions)")
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out / "diagnostics_rollout.png", dpi=80)
        plt.close(fig)
        files.append("diagnostics_rollout.png")
    return files


def _plot_q_probe(result: Any, out: Path, plt: Any) -> str:
    fig, ax = plt.subplots(figsize=(5, 3.5))
    for name, fits in result.q.items():
        ax.plot(result.epsilons, [max(fit.r2, -1.0) for fit in fits.values()], marker="o", label=name)
    ax.set(xlabel="ε", ylabel="held-out R² (clipped at −1)", title=r"$Q^{\pi_\epsilon} \approx \phi^T \eta + c$")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "diagnostics_q_probe.png", dpi=80)
    plt.close(fig)
    return "diagnostics_q_probe.png"


def _diagnose_model(args: argparse.Namespace) -> str:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    from sb3_diffrep.diagnostics.model_quality import model_quality, resolve_sampling
    from sb3_diffrep.diagnostics.probe import q_expressiveness_probe

    model, source = _load(args)
    sampling = resolve_sampling(model, args.sampler, args.levels, args.init)
    print(f"Sampler: {sampling['sampler']}, init: {sampling['init']}, {sampling['steps']} noise levels")
    quality = model_quality(
        model, args.env, args.transitions, args.n_samples, args.rollout_steps, args.n_rollouts, seed=args.seed,
        progress_bar=not args.no_progress, **sampling,
    )  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    files = _plot_model_quality(quality, args.out, plt)
    lines = [
        f"# Diagnostics of {args.model.name} on {args.env}", "",
        f"Sampler: {sampling['sampler']}, init: {sampling['init']}, {sampling['steps']} noise levels; "
        f"{args.n_samples} samples per (s, a). Training transitions (baselines, moment-matched start): {source}.", "",
        f"## One-step model on {args.transitions} held-out transitions", "",
        "Fresh rollouts of the deterministic policy in a separate env. Coverage: share of true s′ inside the central "
        "sample interval per dimension (baselines: Gaussian intervals from their residual std on the training "
        f"transitions). Open loop: {args.n_rollouts} held-out segments, logged actions, the sample mean fed back; "
        "RMSE normalised by the per-dimension std of the training s′.", "",
        quality.to_markdown(), "",
    ]  # fmt: skip
    if args.q_states > 0:
        result = q_expressiveness_probe(
            model, env=args.env, n_states=args.q_states, n_rollouts=args.q_rollouts, horizon=args.q_horizon,
            seed=args.seed, progress_bar=not args.no_progress,
        )  # fmt: skip
        files.append(_plot_q_probe(result, args.out, plt))
        truncation = result.settings["truncation_factor"]
        lines += [
            f"## Q-expressiveness probe ({args.q_states} pairs, {args.q_rollouts} rollouts, H = {args.q_horizon}, "
            f"γ^H = {truncation:.3f})", "", "Held-out R² (relative residual) of Q^{π_ε} ≈ φᵀη + c.", "",
            result.to_markdown(), "",
        ]  # fmt: skip
    lines += ["## Figures", "", *[f"![{name}]({name})" for name in files], ""]
    markdown = "\n".join(lines)
    (args.out / "summary.md").write_text(markdown)
    return markdown


def _frozenlake(args: argparse.Namespace) -> str:
    from sb3_diffrep.diagnostics.frozenlake import format_frozenlake_table, frozenlake_table

    table = frozenlake_table(
        feature_dims=tuple(args.fl_feature_dims), seeds=tuple(range(args.fl_seeds)), train_steps=args.fl_train_steps,
        n_splits=args.fl_splits, progress_bar=not args.no_progress,
    )  # fmt: skip
    markdown = "# FrozenLake table (slippery 4×4)\n\n" + format_frozenlake_table(table) + "\n"
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "summary.md").write_text(markdown)
    return markdown


def main(argv: Sequence[str] | None = None) -> int:
    """
    :param argv: Command-line arguments (``None``: ``sys.argv[1:]``)
    :return: Exit status (0)
    """
    args = build_parser().parse_args(argv)
    for name in ("transitions", "n_samples", "n_rollouts", "levels", "fl_seeds", "fl_splits"):
        if getattr(args, name) <= 0:
            raise ValueError(f"--{name.replace('_', '-')} must be > 0, got {getattr(args, name)}")
    markdown = _frozenlake(args) if args.frozenlake else _diagnose_model(args)
    print(markdown)
    print(f"Wrote {args.out / 'summary.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
