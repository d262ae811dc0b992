"""The Diff-SR mathematics in sb3_diffrep.common, tested on their own."""

import numpy as np
import pytest
import torch as th

from sb3_diffrep.common import (
    NOISE_SCHEDULES,
    EllipticalBonus,
    NoiseSchedule,
    RandomFourierFeatures,
    RFFHead,
    denoising_score_matching_loss,
    make_alpha_bar,
    make_score_head,
    orthonormality_regularizer,
    score_from_prediction,
)


@pytest.mark.parametrize("name", NOISE_SCHEDULES)
@pytest.mark.parametrize("n_levels", [3, 50, 1000])
def test_alpha_bar_monotone_and_in_range(name, n_levels):
    alpha_bar = make_alpha_bar(name, n_levels)
    assert alpha_bar.shape == (n_levels,)
    assert np.all(alpha_bar > 0) and np.all(alpha_bar < 1)
    assert np.all(np.diff(alpha_bar) <= 0)


def test_reference_schedule_values():
    # 2024 code: Beta-CDF(0.3, 0.1), 1000 levels, clipped to [ᾱ_998, ᾱ_1] ≈ [0.391, 0.967]
    alpha_bar = make_alpha_bar("beta_cdf", 1000)
    assert alpha_bar.max() == pytest.approx(0.967, abs=1e-3)
    assert alpha_bar.min() == pytest.approx(0.391, abs=1e-3)
    assert np.median(alpha_bar) == pytest.approx(0.76, abs=0.01)
    # 2025 code: VP, T = 50, ᾱ from 0.996 to 0.0064
    vp = make_alpha_bar("vp", 50)
    assert vp[0] == pytest.approx(0.996, abs=1e-3)
    assert vp[-1] == pytest.approx(0.0064, abs=2e-4)
    # DDPM linear, 1000 levels: ᾱ_1000 ≈ 4e-5
    assert make_alpha_bar("linear", 1000)[-1] == pytest.approx(4e-5, rel=0.1)


def test_perturbation_statistics():
    th.manual_seed(0)
    schedule = NoiseSchedule("vp", 50, noise_scale=0.5)
    x = th.full((20_000, 2), 3.0)
    levels = th.full((20_000,), 10, dtype=th.long)
    noisy, noise, alpha_bar = schedule.perturb(x, levels)
    a = float(schedule.alpha_bar[10])
    assert noisy.mean().item() == pytest.approx(np.sqrt(a) * 3.0, abs=0.02)
    assert noisy.std().item() == pytest.approx(0.5 * np.sqrt(1 - a), rel=0.03)
    th.testing.assert_close(noisy, alpha_bar.sqrt() * x + 0.5 * (1 - alpha_bar).sqrt() * noise)
    # The kernel score is −ε / (σ √(1 − ᾱ))
    th.testing.assert_close(schedule.score(noisy, x, alpha_bar), -noise / (0.5 * (1 - alpha_bar).sqrt()))
    assert schedule.sample_levels(1000).max() < 50


def test_unknown_schedule_and_bad_levels():
    with pytest.raises(ValueError, match="noise_schedule"):
        make_alpha_bar("exponential", 10)
    with pytest.raises(ValueError, match="n_noise_levels"):
        make_alpha_bar("vp", 0)
    with pytest.raises(ValueError, match="noise_scale"):
        NoiseSchedule("vp", 10, noise_scale=-1.0)


def test_loss_targets_agree_at_their_optimum():
    # Each target's loss vanishes exactly at the prediction that score_from_prediction maps to the kernel score.
    th.manual_seed(0)
    schedule = NoiseSchedule("linear", 100, noise_scale=0.7)
    x = th.randn(64, 3)
    levels = schedule.sample_levels(64)
    noisy, noise, alpha_bar = schedule.perturb(x, levels)
    true_score = schedule.score(noisy, x, alpha_bar)
    for target, optimum in [("score", 0.7 * true_score), ("epsilon", noise)]:
        assert denoising_score_matching_loss(optimum, noise, alpha_bar, 0.7, target).item() == pytest.approx(0.0, abs=1e-8)
        th.testing.assert_close(score_from_prediction(optimum, alpha_bar, 0.7, target), true_score, rtol=1e-4, atol=1e-4)
        assert denoising_score_matching_loss(optimum + 0.1, noise, alpha_bar, 0.7, target).item() > 1e-4
    with pytest.raises(ValueError, match="score_target"):
        denoising_score_matching_loss(noise, noise, alpha_bar, 0.7, "x0")


def _linear_gaussian_batch(n, a_mat, b_mat, std):
    s = th.randn(n, 2)
    a = th.rand(n, 1) * 2 - 1
    mean = s @ a_mat.T + a @ b_mat.T
    return s, a, mean, mean + std * th.randn(n, 2)


@pytest.mark.parametrize("score_model", ["bilinear", "energy"])
@pytest.mark.parametrize("target", ["score", "epsilon"])
def test_factorised_score_learns_linear_gaussian(score_model, target):
    """On s′ ∼ N(A s + B a, std² I), the perturbed kernel's score is −(s̃′ − √ᾱ μ) / (ᾱ std² + σ²(1 − ᾱ))."""
    th.manual_seed(0)
    a_mat, b_mat, std, sigma = th.tensor([[0.9, 0.2], [-0.3, 0.8]]), th.tensor([[0.5], [-1.0]]), 0.3, 0.5
    schedule = NoiseSchedule("linear", 100, noise_scale=sigma)
    psi_dim = 8
    psi_net = th.nn.Sequential(th.nn.Linear(3, 64), th.nn.ELU(), th.nn.Linear(64, psi_dim))
    head = make_score_head(score_model, state_dim=2, psi_dim=psi_dim, net_arch=[64, 64])
    optimizer = th.optim.Adam([*psi_net.parameters(), *head.parameters()], lr=3e-3)
    for _ in range(1000):
        s, a, _, next_s = _linear_gaussian_batch(128, a_mat, b_mat, std)
        levels = schedule.sample_levels(128)
        noisy, noise, alpha_bar = schedule.perturb(next_s, levels)
        loss = denoising_score_matching_loss(
            head(psi_net(th.cat([s, a], 1)), noisy, levels, alpha_bar), noise, alpha_bar, sigma, target
        )
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    s, a, mean, next_s = _linear_gaussian_batch(2000, a_mat, b_mat, std)
    levels = schedule.sample_levels(2000)
    noisy, _, alpha_bar = schedule.perturb(next_s, levels)
    analytic = -(noisy - alpha_bar.sqrt() * mean) / (alpha_bar * std**2 + sigma**2 * (1 - alpha_bar))
    estimate = score_from_prediction(head(psi_net(th.cat([s, a], 1)), noisy, levels, alpha_bar), alpha_bar, sigma, target)
    # Compare in the DSM's natural weighting λ(β) = b_β² (b_β = σ√(1 − ᾱ)), i.e. b_β·score, so that the few
    # near-noise-free levels (where the ε → score conversion divides by ≈ 0) do not dominate the error.
    scale = sigma * (1 - alpha_bar).sqrt()
    relative_error = ((scale * (estimate - analytic)).pow(2).sum() / (scale * analytic).pow(2).sum()).item()
    # An untrained head has relative error ≈ 1; the fitted one must explain most of the analytic score.
    assert relative_error < 0.1, relative_error


def test_score_heads_shapes_and_gradient_routing():
    for score_model in ["bilinear", "energy"]:
        for embedding in ["alpha_bar", "sinusoidal"]:
            head = make_score_head(score_model, state_dim=5, psi_dim=4, net_arch=[16], noise_embedding=embedding)
            psi = th.randn(7, 4, requires_grad=True)
            out = head(psi, th.randn(7, 5), th.randint(0, 10, (7,)), th.rand(7, 1))
            assert out.shape == (7, 5)
            out.sum().backward()
            assert psi.grad is not None and psi.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="score_model"):
        make_score_head("mlp", state_dim=5, psi_dim=4, net_arch=[16])


def test_rff_head():
    for kind, width in [("sin", 6), ("sincos", 12)]:
        assert RandomFourierFeatures(4, 6, kind)(th.randn(3, 4)).shape == (3, width)
    head = RFFHead(4, 6, [8, 5], kind="sincos", layer_norm=True)
    phi, pre = head.features(th.randn(3, 4))
    assert phi.shape == pre.shape == (3, 5)
    th.testing.assert_close(phi, th.nn.functional.elu(pre))
    assert head(th.randn(3, 4)).shape == (3, 1)
    linear = RFFHead(4, 6, [])  # no hidden layer: φ is RFF(ψ), and Q is linear on it (net_arch=[], #27)
    psi = th.randn(3, 4)
    phi, pre = linear.features(psi)
    assert linear.features_dim == 6 and th.equal(phi, linear.rff(psi)) and th.equal(phi, pre)
    with pytest.raises(ValueError, match="rff_kind"):
        RandomFourierFeatures(4, 6, "cos")


def test_orthonormality_regularizer_matches_definition():
    th.manual_seed(0)
    x = th.randn(10, 4)
    n, d = x.shape
    brute = sum((x[i] @ x[j]) ** 2 for i in range(n) for j in range(n) if i != j) / (n * (n - 1))
    brute = brute - 2 / d * (x.pow(2).sum(1)).mean() + 1 / d
    assert orthonormality_regularizer(x).item() == pytest.approx(brute.item(), rel=1e-5)
    # Features with E[xxᵀ] = I/d minimise ‖E[xxᵀ] − I/d‖²: the estimate is ≈ 0 there and larger when scaled.
    iso = th.randn(4000, 4) / 2.0
    assert abs(orthonormality_regularizer(iso).item()) < 0.03
    # E[xxᵀ] = 9I/4: ‖9I/4 − I/4‖²_F = 16 minus the omitted diagonal fourth-moment part; far from 0
    assert orthonormality_regularizer(3 * iso).item() > 5.0


def test_elliptical_bonus():
    bonus = EllipticalBonus(3, coef=2.0, regularization=1.0, momentum=1.0, update_interval=1)
    # Before any data, Σ = λI: b = c ‖φ‖ / √λ
    phi = th.tensor([[1.0, 0.0, 0.0]])
    assert bonus(phi).item() == pytest.approx(2.0)
    # Data only along e1: the bonus shrinks along e1 and stays large along e2
    data = th.zeros(64, 3)
    data[:, 0] = 1.0
    bonus.update(data, n_samples=100)
    # Σ = I + 100 e1e1ᵀ: b(e1) = 2/√101
    assert bonus(phi).item() == pytest.approx(2.0 / np.sqrt(101), rel=1e-4)
    assert bonus(th.tensor([[0.0, 1.0, 0.0]])).item() == pytest.approx(2.0, rel=1e-4)
    with pytest.raises(ValueError, match="ucb_coef"):
        EllipticalBonus(3, coef=0.0)
