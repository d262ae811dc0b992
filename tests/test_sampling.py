"""
Reverse-time samplers (``sb3_diffrep.common.sampling``) on analytic scores, and ``DiffRepSAC.sample_next_observations``:
units, shapes, errors, and the one-step model of a linear-Gaussian env.
"""

import numpy as np
import pytest
import torch as th
from scipy import stats
from stable_baselines3 import HerReplayBuffer
from stable_baselines3.common.envs import FakeImageEnv
from stable_baselines3.common.vec_env import DummyVecEnv, VecFrameStack, VecNormalize

from sb3_diffrep import DiffRepSAC
from sb3_diffrep.common.noise_schedules import NoiseSchedule
from sb3_diffrep.common.model_sampling import model_score_fn
from sb3_diffrep.common.sampling import (
    ancestral_sample,
    annealed_langevin_sample,
    gaussian_mixture_score_fn,
    initial_sample,
    sample,
    sampling_levels,
)
from tests.goal_env import PointGoalEnv
from tests.helpers import tiny_kwargs
from tests.linear_gaussian_env import NOISE_STD, A, B, LinearGaussianEnv

#: (weights, means, covariances) of the two test laws of s′ ∈ R².
GAUSSIAN = ([1.0], [[1.5, -1.0]], [[[0.5, 0.2], [0.2, 0.3]]])
MIXTURE = ([0.3, 0.7], [[-1.5, 0.0], [1.5, 0.5]], [0.1 * np.eye(2), 0.1 * np.eye(2)])
LAWS = {"gaussian": GAUSSIAN, "mixture": MIXTURE}
N_SAMPLES = 2000


def _schedule(name: str) -> NoiseSchedule:
    """VP-50 (σ = 1, reaches ᾱ ≈ 0.006) or the 2024 beta_cdf-1000 table (σ = 0.449, ᾱ ∈ [0.391, 0.967])."""
    return NoiseSchedule("vp", 50, 1.0) if name == "vp" else NoiseSchedule("beta_cdf", 1000, 0.449)


def _moments(law):
    weights, means, covariances = (np.asarray(t, dtype=np.float64) for t in law)
    mean = weights @ means
    covariance = sum(w * (c + np.outer(m - mean, m - mean)) for w, m, c in zip(weights, means, covariances, strict=True))
    return mean, covariance


def _ks(samples: np.ndarray, law) -> float:
    """Largest one-sample KS statistic over the coordinates, against the analytic marginal CDFs of the mixture."""
    weights, means, covariances = (np.asarray(t, dtype=np.float64) for t in law)
    statistics = []
    for dim in range(samples.shape[1]):
        stds = np.sqrt(covariances[:, dim, dim])

        def cdf(x, dim=dim, stds=stds):
            return sum(w * stats.norm.cdf(x, m[dim], s) for w, m, s in zip(weights, means, stds, strict=True))

        statistics.append(stats.kstest(samples[:, dim], cdf).statistic)
    return max(statistics)


def _run(sampler: str, schedule_name: str, law_name: str, init: str) -> tuple[np.ndarray, float]:
    """Samples and their KS statistic; Langevin visits 250 of the 1000 beta_cdf levels (3 score calls per level)."""
    schedule, law = _schedule(schedule_name), LAWS[law_name]
    mean, covariance = _moments(law)
    score_fn = gaussian_mixture_score_fn(schedule, *(th.as_tensor(np.asarray(t)) for t in law))
    generator = th.Generator().manual_seed(0)
    levels = sampling_levels(schedule, 250 if sampler == "langevin" and schedule_name == "beta_cdf" else None)
    samples = sample(
        sampler, score_fn, schedule, (N_SAMPLES, 2), levels=levels, init=init, mean=mean, covariance=covariance,
        generator=generator,
    ).numpy()  # fmt: skip
    return samples, _ks(samples, law)


@pytest.mark.parametrize("law_name", ["gaussian", "mixture"])
@pytest.mark.parametrize("sampler", ["langevin", "ancestral"])
def test_vp_standard_init_recovers_law(sampler, law_name):
    """VP-50 reaches ᾱ ≈ 0, so N(0, σ²I) is the right start: moments within 0.06 (mean) and 12% (std), KS < 0.05."""
    samples, ks = _run(sampler, "vp", law_name, "standard")
    mean, covariance = _moments(LAWS[law_name])
    np.testing.assert_allclose(samples.mean(0), mean, atol=0.06)
    np.testing.assert_allclose(samples.std(0), np.sqrt(np.diag(covariance)), rtol=0.12)
    assert ks < 0.05, ks


@pytest.mark.parametrize("law_name", ["gaussian", "mixture"])
@pytest.mark.parametrize("sampler", ["langevin", "ancestral"])
def test_beta_cdf_needs_moment_matched_init(sampler, law_name):
    """
    The 2024 table stops at ᾱ = 0.391: from the moment-matched start the samplers recover the law (KS < 0.12, mean within
    0.1), from N(0, σ²I) the ancestral sampler cannot (KS ≥ 0.25) and Langevin mixes too slowly between the two modes.
    """
    matched, ks_matched = _run(sampler, "beta_cdf", law_name, "moment-matched")
    _, ks_standard = _run(sampler, "beta_cdf", law_name, "standard")
    mean, _ = _moments(LAWS[law_name])
    np.testing.assert_allclose(matched.mean(0), mean, atol=0.1)
    assert ks_matched < 0.12, ks_matched
    if sampler == "ancestral":
        assert ks_standard > 0.25 and ks_standard > 3 * ks_matched, (ks_standard, ks_matched)
    elif law_name == "mixture":
        assert ks_standard > 2 * ks_matched + 0.02, (ks_standard, ks_matched)
    else:  # a Gaussian mixes fast enough at the noisiest levels: no worse, not better
        assert ks_matched <= ks_standard + 0.01, (ks_standard, ks_matched)


def test_ancestral_forward_variance_fixes_coarse_table_spread():
    """On VP-50 the posterior variance σ²β̃ gives a std 7–8% low; the forward variance σ²(1 − α) within 3%."""
    schedule = _schedule("vp")
    _, covariance = _moments(GAUSSIAN)
    score_fn = gaussian_mixture_score_fn(schedule, *(th.as_tensor(np.asarray(t)) for t in GAUSSIAN))
    std = {}
    for variance in ("posterior", "forward"):
        samples = ancestral_sample(
            score_fn, schedule, (N_SAMPLES, 2), variance=variance, generator=th.Generator().manual_seed(0)
        )
        std[variance] = samples.numpy().std(0) / np.sqrt(np.diag(covariance))
    assert np.all(std["posterior"] < 0.95), std
    np.testing.assert_allclose(std["forward"], 1.0, atol=0.03)


def test_moment_matched_init_has_the_moments_of_the_noisiest_level():
    schedule = _schedule("beta_cdf")
    mean, covariance = _moments(GAUSSIAN)
    x = initial_sample(schedule, (20_000, 2), 999, "moment-matched", th.tensor(mean), th.tensor(covariance))
    alpha_bar = float(schedule.alpha_bar[999])
    expected = alpha_bar * covariance + 0.449**2 * (1 - alpha_bar) * np.eye(2)
    np.testing.assert_allclose(x.mean(0).numpy(), np.sqrt(alpha_bar) * mean, atol=0.02)
    np.testing.assert_allclose(np.cov(x.numpy().T), expected, atol=0.02)


def test_sampler_settings_and_errors():
    schedule = _schedule("vp")
    score_fn = gaussian_mixture_score_fn(schedule, *(th.as_tensor(np.asarray(t)) for t in GAUSSIAN))
    levels = sampling_levels(schedule, 10)
    assert levels[0] == 49 and levels[-1] == 0 and len(levels) == 10 and bool((levels[1:] < levels[:-1]).all())
    generator = th.Generator().manual_seed(1)
    first = ancestral_sample(score_fn, schedule, (5, 2), levels=levels, generator=generator)
    again = ancestral_sample(score_fn, schedule, (5, 2), levels=levels, generator=th.Generator().manual_seed(1))
    th.testing.assert_close(first, again)
    with pytest.raises(ValueError, match="Unknown sampler"):
        sample("euler", score_fn, schedule, (5, 2))
    with pytest.raises(ValueError, match="Unknown init"):
        ancestral_sample(score_fn, schedule, (5, 2), init="zeros")
    with pytest.raises(ValueError, match="needs the clean targets' mean and covariance"):
        ancestral_sample(score_fn, schedule, (5, 2), init="moment-matched")
    with pytest.raises(ValueError, match="strictly decreasing"):
        ancestral_sample(score_fn, schedule, (5, 2), levels=[0, 10])
    with pytest.raises(ValueError, match="steps_per_level"):
        annealed_langevin_sample(score_fn, schedule, (5, 2), steps_per_level=0)
    with pytest.raises(ValueError, match="steps"):
        sampling_levels(schedule, 51)


def _buffer_pairs(model: DiffRepSAC, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` stored (s, a) pairs spread over the replay buffer, in env units (raw observations, unscaled actions)."""
    buffer = model.replay_buffer
    indices = np.linspace(0, buffer.size() - 1, n).astype(int)
    return buffer.observations[indices, 0], model.policy.unscale_action(buffer.actions[indices, 0])


@pytest.mark.slow
def test_one_step_model_of_linear_gaussian_env():
    """
    After 1000 env steps (uniform-random actions, default beta_cdf schedule), the sample means are within 0.08 on average
    (0.2 at worst) of A s + B a, against 0.28 for the marginal mean, and the spreads within a factor 1.6 of the noise.
    """
    th.set_num_threads(1)
    kwargs = tiny_kwargs(
        learning_starts=100, representation_updates=4, representation_lr=3e-3, batch_size=128, exploration_epsilon=1.0,
        n_noise_levels=1000, policy_kwargs=dict(score_net_arch=[64, 64], psi_net_arch=[64]),
    )  # fmt: skip
    model = DiffRepSAC("MlpPolicy", LinearGaussianEnv(), seed=0, **kwargs)
    model.learn(1000)
    observations, actions = _buffer_pairs(model, 16)
    expected = observations @ A.T + actions @ B.T
    for sampler in ("langevin", "ancestral"):
        samples = model.sample_next_observations(observations, actions, n_samples=200, sampler=sampler, steps=200, seed=0)
        assert samples.shape == (16, 200, 2)
        error = np.abs(samples.mean(1) - expected)
        assert error.mean() < 0.08 and error.max() < 0.2, (sampler, error)
        ratio = samples.std(1).mean(0) / NOISE_STD
        assert np.all(ratio > 1 / 1.6) and np.all(ratio < 1.6), (sampler, ratio)


def _trained(env, policy: str = "MlpPolicy", steps: int = 120, **options) -> DiffRepSAC:
    model = DiffRepSAC(policy, env, buffer_size=400, seed=0, **tiny_kwargs(learning_starts=100, **options))
    return model.learn(steps)


def test_vec_normalize_units():
    """Inputs are normalised and samples un-normalised with the VecNormalize statistics (exactly)."""
    env = VecNormalize(DummyVecEnv([LinearGaussianEnv]), norm_reward=False)
    model = _trained(env)
    observations, actions = _buffer_pairs(model, 4)
    samples = model.sample_next_observations(observations, actions, n_samples=3, steps=5, seed=2, init="standard")
    assert samples.shape == (4, 3, 2) and samples.dtype == np.float32
    normalized_obs = env.normalize_obs(observations)
    model._vec_normalize_env = None  # the same model, read in normalised units
    normalized = model.sample_next_observations(normalized_obs, actions, n_samples=3, steps=5, seed=2, init="standard")
    model._vec_normalize_env = env
    rms = env.obs_rms
    np.testing.assert_allclose(samples, normalized * np.sqrt(rms.var + env.epsilon) + rms.mean, rtol=1e-4, atol=1e-5)
    assert not np.allclose(samples, normalized, atol=1e-2)


def test_stacked_frames_return_newest_frame():
    env = VecFrameStack(DummyVecEnv([LinearGaussianEnv]), n_stack=3)
    model = _trained(env)
    observations = env.reset()
    samples = model.sample_next_observations(observations, np.zeros((1, 1)), n_samples=4, steps=5, sampler="ancestral")
    assert model.policy.stacked_frames == 3 and observations.shape == (1, 6)
    assert samples.shape == (1, 4, 2)
    single = model.sample_next_observations(observations[0], np.zeros(1), n_samples=2, steps=5)  # one, unbatched
    assert single.shape == (1, 2, 2)


@pytest.mark.parametrize("keys", [None, ["observation", "achieved_goal"]])
def test_dict_goal_targets_return_diffused_keys(keys):
    her = dict(replay_buffer_class=HerReplayBuffer, replay_buffer_kwargs=dict(n_sampled_goal=2))
    model = _trained(PointGoalEnv(), "MultiInputPolicy", steps=130, **her, policy_kwargs=dict(diffusion_target_keys=keys))
    observation, _ = PointGoalEnv().reset(seed=0)
    batch = {key: np.stack([value, value]) for key, value in observation.items()}
    samples = model.sample_next_observations(batch, np.zeros((2, 2)), n_samples=3, steps=5)
    assert isinstance(samples, dict) and list(samples) == (keys or ["observation"])
    assert samples["observation"].shape == (2, 3, 4)
    if keys:
        assert samples["achieved_goal"].shape == (2, 3, 2)


def test_cnn_policy_returns_target_latents():
    env = FakeImageEnv(action_dim=2, screen_height=40, screen_width=40, n_channels=1, discrete=False)
    model = _trained(env, "CnnPolicy", policy_kwargs=dict(features_extractor_kwargs=dict(features_dim=8)))
    observations = np.stack([env.reset()[0]] * 2)
    actions = np.zeros((2, *model.action_space.shape))
    samples = model.sample_next_observations(observations, actions, n_samples=3, steps=5)
    assert samples.shape == (2, 3, 8)


@pytest.mark.parametrize("score_model", ["bilinear", "energy"])
@pytest.mark.parametrize("score_target", ["score", "epsilon"])
def test_model_score_fn_converts_each_head_and_target(score_model, score_target):
    """The adapter gives score_from_prediction(ψᵀζ) for each head and target; sampling runs and is finite for all four."""
    model = DiffRepSAC(
        "MlpPolicy",
        LinearGaussianEnv(),
        seed=0,
        **tiny_kwargs(score_target=score_target, policy_kwargs=dict(score_model=score_model)),
    )
    psi = th.randn(6, 16)
    x, levels = th.randn(6, 2), th.arange(6)
    alpha_bar = model.diffusion_schedule.alpha_bar[levels].unsqueeze(-1)
    with th.no_grad():
        prediction = model.representation.score_head(psi, x, levels, alpha_bar)
        score = model_score_fn(model, psi)(x, levels, alpha_bar)
    expected = prediction / 0.449 if score_target == "score" else -prediction / (0.449 * (1 - alpha_bar).sqrt())
    th.testing.assert_close(score, expected)
    for sampler in ("langevin", "ancestral"):
        samples = model.sample_next_observations(np.zeros((2, 2)), np.zeros((2, 1)), n_samples=2, sampler=sampler, steps=4)
        assert samples.shape == (2, 2, 2) and np.isfinite(samples).all()


def test_sample_next_observations_errors():
    model = DiffRepSAC("MlpPolicy", LinearGaussianEnv(), seed=0, **tiny_kwargs())
    observations, actions = np.zeros((2, 2)), np.zeros((2, 1))
    with pytest.raises(ValueError, match="n_samples must be an int > 0"):
        model.sample_next_observations(observations, actions, n_samples=0)
    with pytest.raises(ValueError, match="Unknown sampler"):
        model.sample_next_observations(observations, actions, sampler="euler")
    with pytest.raises(ValueError, match=r"has shape \(2, 3\)"):
        model.sample_next_observations(np.zeros((2, 3)), actions)
    with pytest.raises(ValueError, match="actions must have shape"):
        model.sample_next_observations(observations, np.zeros((3, 1)))
    with pytest.raises(ValueError, match="replay buffer, which is empty"):
        model.sample_next_observations(observations, actions, init="moment-matched")
    # empty buffer: the standard init; no global random state is consumed
    state = np.random.get_state()[1].copy(), th.random.get_rng_state().clone()
    samples = model.sample_next_observations(observations, actions, n_samples=2, steps=3, seed=0)
    assert samples.shape == (2, 2, 2)
    assert np.array_equal(np.random.get_state()[1], state[0]) and th.equal(th.random.get_rng_state(), state[1])
