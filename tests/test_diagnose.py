"""Model-quality diagnostics, the diagnose command and the diagnostics callback (issue #12, parts 2 and 5)."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.logger import configure

from sb3_diffrep import DiffRepSAC
from sb3_diffrep.diagnose import main
from sb3_diffrep.diagnostics import LinearBaselines, RepresentationDiagnosticsCallback, model_quality, per_dimension_r2
from sb3_diffrep.diagnostics.model_quality import buffer_transitions, gaussian_coverage, sample_coverage
from tests.helpers import tiny_kwargs
from tests.linear_gaussian_env import A, B, NOISE_STD, LinearGaussianEnv

TINY_SIZES = dict(n_transitions=12, n_samples=8, rollout_steps=3, n_rollouts=2, steps=10, progress_bar=False)
# Small sizes as options of the command (the probe's too), for a model of tiny_kwargs.
COMMAND_SIZES = [
    "--transitions", "10", "--n-samples", "4", "--rollout-steps", "3", "--n-rollouts", "2", "--levels", "10",
    "--q-states", "6", "--q-rollouts", "1", "--q-horizon", "5", "--no-progress", "--buffer-transitions", "50",
]  # fmt: skip


@pytest.fixture(scope="module")
def pendulum_model():
    th.set_num_threads(1)
    return DiffRepSAC("MlpPolicy", "Pendulum-v1", seed=0, **tiny_kwargs()).learn(200)


def test_metrics_on_exact_arrays():
    rng = np.random.default_rng(0)
    truth = rng.normal(size=(4000, 2))
    np.testing.assert_allclose(per_dimension_r2(truth, truth), 1.0)
    np.testing.assert_allclose(per_dimension_r2(truth, np.zeros_like(truth) + truth.mean(0)), 0.0, atol=1e-12)
    # Samples from the true conditional law N(0, 1) around a zero mean: coverage matches the level.
    samples = rng.normal(size=(4000, 400, 2))
    for level in (0.5, 0.9):
        assert np.all(np.abs(sample_coverage(truth, samples, level) - level) < 0.03)
        assert np.all(np.abs(gaussian_coverage(truth, np.zeros_like(truth), np.ones(2), level) - level) < 0.03)
    # Perfect samples (every sample equals the truth) cover every point; a too narrow spread covers few.
    np.testing.assert_allclose(sample_coverage(truth, np.repeat(truth[:, None], 5, axis=1), 0.5), 1.0)
    assert np.all(sample_coverage(truth, 0.1 * samples, 0.9) < 0.2)
    with pytest.raises(ValueError, match="level"):
        sample_coverage(truth, samples, 1.5)
    with pytest.raises(ValueError, match="same shape"):
        per_dimension_r2(truth, truth[:, :1])


def test_linear_baseline_recovers_linear_gaussian_law():
    rng = np.random.default_rng(1)
    states, actions = rng.normal(size=(5000, 2)), rng.uniform(-1, 1, size=(5000, 1))
    next_states = states @ A.T + actions @ B.T + NOISE_STD * rng.normal(size=(5000, 2))
    baselines = LinearBaselines.fit(states, actions, next_states)
    np.testing.assert_allclose(baselines.coef.T, np.concatenate([A, B], axis=1), atol=0.02)
    np.testing.assert_allclose(baselines.residual_std["linear"], NOISE_STD, rtol=0.05)
    np.testing.assert_allclose(baselines.predict("identity", states, actions), states)


def test_model_quality_on_linear_gaussian_env():
    model = DiffRepSAC("MlpPolicy", LinearGaussianEnv(), seed=0, **tiny_kwargs(exploration_epsilon=1.0))
    model.learn(150)
    quality = model_quality(model, LinearGaussianEnv(), **TINY_SIZES)
    for method in ("model", "identity", "linear"):
        assert quality.r2[method].shape == (2,) and np.isfinite(quality.r2[method]).all()
        assert set(quality.coverage[method]) == {0.5, 0.9}
        assert quality.rollout_error[method].shape == (3,)
    # 150 transitions of a linear-Gaussian law: the least-squares baseline is nearly the truth.
    assert quality.r2["linear"].min() > 0.8
    assert quality.settings["init"] == "moment-matched" and quality.settings["steps"] == 10
    scalars = quality.scalars()
    assert {"next_state_r2", "next_state_r2_linear", "coverage_90", "rollout_nrmse_final_linear"} <= set(scalars)
    assert "| linear A[s; a] + b |" in quality.to_markdown()
    assert buffer_transitions(model)[0].shape == (150, 2)


def test_model_quality_errors(pendulum_model):
    with pytest.raises(ValueError, match="Env mismatch"):
        model_quality(pendulum_model, "MountainCarContinuous-v0", **TINY_SIZES)
    with pytest.raises(ValueError, match="n_samples"):
        model_quality(pendulum_model, **{**TINY_SIZES, "n_samples": 0})
    sac = SAC("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[8]), buffer_size=10)
    with pytest.raises(ValueError, match="score head"):
        model_quality(sac, **TINY_SIZES)
    with pytest.raises(ValueError, match="score head"):
        RepresentationDiagnosticsCallback(eval_freq=10).init_callback(sac)
    with pytest.raises(ValueError, match="n_samples"):
        RepresentationDiagnosticsCallback(eval_freq=10, n_samples=0)
    with pytest.raises(ValueError, match="Env mismatch"):
        RepresentationDiagnosticsCallback(eval_freq=10, eval_env="MountainCarContinuous-v0").init_callback(pendulum_model)


def test_command_writes_summary_and_figures(pendulum_model, tmp_path):
    pendulum_model.save(tmp_path / "model.zip")
    pendulum_model.save_replay_buffer(tmp_path / "buffer.pkl")
    sizes = COMMAND_SIZES[:-2]  # the replay buffer given
    base = ["--model", str(tmp_path / "model.zip"), "--env", "Pendulum-v1"]
    assert main([*base, "--out", str(tmp_path / "out"), "--replay-buffer", str(tmp_path / "buffer.pkl"), *sizes]) == 0
    files = {"summary.md", "diagnostics_next_state_scatter.png", "diagnostics_scores.png", "diagnostics_rollout.png"}
    assert files | {"diagnostics_q_probe.png"} <= {path.name for path in (tmp_path / "out").iterdir()}
    summary = (tmp_path / "out" / "summary.md").read_text()
    assert "Sampler: langevin, init: moment-matched, 10 noise levels" in summary
    assert "| linear A[s; a] + b |" in summary and "| trained |" in summary and "200 transitions" in summary
    # Without a buffer: fresh transitions, said so in the summary.
    assert main([*base, "--out", str(tmp_path / "fresh"), "--buffer-transitions", "50", *sizes[:10], "--q-states", "0"]) == 0
    assert "no replay buffer given" in (tmp_path / "fresh" / "summary.md").read_text()
    with pytest.raises(ValueError, match="Env mismatch"):
        main(["--model", str(tmp_path / "model.zip"), "--env", "MountainCarContinuous-v0", "--out", str(tmp_path / "x")])
    with pytest.raises(ValueError, match="n-samples"):
        main([*base, "--out", str(tmp_path / "x"), "--n-samples", "0"])


def test_command_frozenlake(tmp_path):
    argv = ["--frozenlake", "--out", str(tmp_path), "--fl-seeds", "1", "--fl-train-steps", "10", "--fl-feature-dims", "8"]
    assert main([*argv, "--fl-splits", "2", "--no-progress"]) == 0
    summary = (tmp_path / "summary.md").read_text()
    assert "rebuttal (Diff-SR)" in summary and "| raw [coords; one-hot] | 8 |" in summary


def _train(callback=None) -> DiffRepSAC:
    model = DiffRepSAC("MlpPolicy", "Pendulum-v1", seed=0, **tiny_kwargs())
    model.set_logger(configure(None, []))
    return model.learn(230, callback=callback)


def test_callback_logs_keys_and_leaves_training_bit_identical():
    th.set_num_threads(1)
    callback = RepresentationDiagnosticsCallback(
        eval_freq=60, n_transitions=8, n_samples=4, rollout_steps=2, n_rollouts=2, steps=8, q_probe=True,
        q_probe_kwargs=dict(n_states=5, horizon=4),
    )  # fmt: skip
    with_callback, without = _train(callback), _train()
    logged = with_callback.logger.name_to_value
    for key in ("next_state_r2", "next_state_r2_linear", "coverage_50", "rollout_nrmse_final"):
        assert f"diagnostics/{key}" in logged and np.isfinite(logged[f"diagnostics/{key}"])
    assert "diagnostics/q_probe_r2" in logged  # held out: 2 of 5 pairs, so R² may be −inf
    assert set(callback.last_scalars) >= {"next_state_r2", "q_probe_r2_untrained", "q_probe_r2_rff"}
    params, reference = with_callback.policy.state_dict(), without.policy.state_dict()
    assert all(th.equal(params[key], reference[key]) for key in reference)
    optimizers = (with_callback.representation.optimizer, without.representation.optimizer)
    first, second = (optimizer.state_dict()["state"] for optimizer in optimizers)
    assert all(th.equal(first[i]["exp_avg"], second[i]["exp_avg"]) for i in second)
    assert with_callback.num_timesteps == without.num_timesteps == 230


def test_callback_builds_eval_env_from_the_model_spec(pendulum_model):
    callback = RepresentationDiagnosticsCallback(eval_freq=1, **{k: v for k, v in TINY_SIZES.items() if k != "progress_bar"})
    callback.init_callback(pendulum_model)
    assert isinstance(callback._env, gym.Env) and callback._env.spec.id == "Pendulum-v1"
    assert callback._env is not pendulum_model.get_env()
    scalars = callback.evaluate()
    assert "next_state_r2" in scalars and "q_probe_r2" not in scalars


@pytest.mark.slow
def test_model_quality_calibrated_on_linear_gaussian_env():
    """
    A known law, s′ = A s + B a + N(0, diag(NOISE_STD²)): the linear baseline is the best predictor and its Gaussian
    intervals are calibrated; after 1000 steps the model's sample mean is within 0.05 of its R² (measured 0.816 against
    0.838) and its intervals cover about their level (measured 0.56 and 0.94).
    """
    th.set_num_threads(1)
    kwargs = tiny_kwargs(
        learning_starts=100, representation_updates=4, representation_lr=3e-3, batch_size=128, exploration_epsilon=1.0,
        n_noise_levels=1000, policy_kwargs=dict(score_net_arch=[64, 64], psi_net_arch=[64]),
    )  # fmt: skip
    model = DiffRepSAC("MlpPolicy", LinearGaussianEnv(), seed=0, **kwargs).learn(1000)
    quality = model_quality(model, LinearGaussianEnv(), n_transitions=200, n_samples=64, rollout_steps=0, progress_bar=False)
    assert np.mean(quality.r2["model"]) > np.mean(quality.r2["linear"]) - 0.05
    for level in (0.5, 0.9):
        assert abs(np.mean(quality.coverage["linear"][level]) - level) < 0.07
        assert abs(np.mean(quality.coverage["model"][level]) - level) < 0.1


def test_command_reads_a_diffrep_crossq_model(tmp_path):
    """DiffRepCrossQ through the command (its class read from the file), BRN running statistics left as they were."""
    from sb3_diffrep import DiffRepCrossQ
    from sb3_diffrep.diagnose import model_class
    from tests.test_diffrep_crossq import tiny

    th.set_num_threads(1)
    model = DiffRepCrossQ("MlpPolicy", "Pendulum-v1", **tiny()).learn(200)
    model.save(tmp_path / "crossq.zip")
    assert model_class(tmp_path / "crossq.zip") is DiffRepCrossQ
    assert model_class(tmp_path / "crossq") is DiffRepCrossQ  # the suffix may be left out, as for SB3's load
    argv = ["--model", str(tmp_path / "crossq.zip"), "--env", "Pendulum-v1", "--out", str(tmp_path / "out"), *COMMAND_SIZES]
    assert main(argv) == 0
    summary = (tmp_path / "out" / "summary.md").read_text()
    assert "| trained |" in summary and "no replay buffer given" in summary
    # The probe's features leave the batch renormalisation untouched and the policy in its training mode.
    statistics = {name: value.clone() for name, value in model.policy.critic.named_buffers()}  # ra_mean, ra_var, steps
    assert any(name.endswith("ra_mean") for name in statistics)
    model.policy.set_training_mode(True)
    from sb3_diffrep.diagnostics.probe import critic_features

    phi = critic_features(model.policy, np.zeros((5, 3), dtype=np.float32), np.zeros((5, 1), dtype=np.float32))
    assert phi.shape == (5, model.policy.critic.q_networks[0].features_dim)
    assert model.policy.critic.training
    for name, value in model.policy.critic.named_buffers():
        assert th.equal(value, statistics[name]), name
    # A file of another algorithm: refused by name unless --algo says how to load it.
    SAC("MlpPolicy", "Pendulum-v1", learning_starts=10, buffer_size=100).save(tmp_path / "sac.zip")
    with pytest.raises(ValueError, match="not a saved DiffRepSAC, DiffRepCrossQ or DiffRepTD3"):
        model_class(tmp_path / "sac.zip")
    with pytest.raises(ValueError, match="no such file"):
        model_class(tmp_path / "missing.zip")
    (tmp_path / "not_a_model.zip").write_text("text")
    with pytest.raises(ValueError, match="could not read the saved model's class"):
        model_class(tmp_path / "not_a_model.zip")
    assert model_class(tmp_path / "sac.zip", "diffrep_crossq") is DiffRepCrossQ


def test_command_reads_a_diffrep_td3_model(tmp_path):
    """DiffRepTD3 through the command: its class read from the file (a str path as well as a Path), every section written."""
    from sb3_diffrep import DiffRepTD3
    from sb3_diffrep.diagnose import model_class

    th.set_num_threads(1)
    DiffRepTD3("MlpPolicy", "Pendulum-v1", seed=0, **tiny_kwargs()).learn(200).save(tmp_path / "td3.zip")
    assert model_class(tmp_path / "td3.zip") is DiffRepTD3
    assert model_class(str(tmp_path / "td3")) is DiffRepTD3
    argv = ["--model", str(tmp_path / "td3.zip"), "--env", "Pendulum-v1", "--out", str(tmp_path / "out"), *COMMAND_SIZES]
    assert main(argv) == 0
    summary = (tmp_path / "out" / "summary.md").read_text()
    assert "| Diff-SR samples (mean) |" in summary and "## Q-expressiveness probe" in summary and "| trained |" in summary
