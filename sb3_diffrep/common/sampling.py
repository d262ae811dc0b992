"""
Reverse-time samplers of the perturbed next-state law, driven only by a score function and a :class:`NoiseSchedule`.

Diff-SR never samples its diffusion model during training; these samplers exist to *inspect* what ψ(s, a) has learned
(one-step model quality, generated next states). They use the library's forward kernel (paper Sec. 3.2)

    q_β(s̃′ | s′) = N(s̃′; √ᾱ_k s′, σ² (1 − ᾱ_k) I),    k = 0 .. K − 1 (least to most noisy),

and a callable ``score_fn(x, levels, alpha_bar) ≈ ∇_x log p_k(x)`` of the perturbed law ``p_k`` at level ``k``
(``x``: ``(N, S)``, ``levels``: long ``(N,)``, ``alpha_bar``: ``(N, 1)``). Both samplers end with Tweedie's
denoised mean ``E[s′ | s̃′] = (s̃′ + σ²(1 − ᾱ_0) ∇log p_0(s̃′)) / √ᾱ_0`` at the least noisy level visited.

**Where to start.** The noisiest perturbed law is ``p_K = law(√ᾱ_K s′ + σ√(1 − ᾱ_K) ε)``. It is ``N(0, σ² I)``
only when ``ᾱ_K ≈ 0`` (VP-50: ``ᾱ_K = 0.0064``). The 2024 schedule stops at ``ᾱ_K = 0.391``, where ``p_K`` still
carries ``√0.391 s′``, so a sampler started from ``N(0, σ² I)`` begins far from ``p_K`` and the few low-noise levels
cannot carry it back. ``init="moment-matched"`` starts instead from the Gaussian with the moments of ``p_K``,

    x_K ~ N(√ᾱ_K m, ᾱ_K C + σ² (1 − ᾱ_K) I),

with ``m``, ``C`` the mean and covariance of the clean targets (e.g. the empirical moments of the replay buffer's
diffusion targets); this is exact when ``s′`` is Gaussian and the score model corrects the rest.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch as th

from sb3_diffrep.common.noise_schedules import NoiseSchedule

#: ``score_fn(x, levels, alpha_bar) -> ∇_x log p_k(x)``; ``x`` and the score ``(N, S)``, ``levels`` ``(N,)``,
#: ``alpha_bar`` ``(N, 1)``.
ScoreFn = Callable[[th.Tensor, th.Tensor, th.Tensor], th.Tensor]

SAMPLERS = ("langevin", "ancestral")
INITS = ("standard", "moment-matched")

#: Default Langevin step-size constant ``c`` in ``η_k = c · σ² (1 − ᾱ_k)`` (see :func:`annealed_langevin_sample`).
LANGEVIN_STEP_SIZE = 0.5


def sampling_levels(schedule: NoiseSchedule, n_levels: int | None = None) -> th.Tensor:
    """
    The levels a sampler visits, from the noisiest to the least noisy.

    :param schedule: The noise schedule
    :param n_levels: ``None``: every level; otherwise this many levels evenly spaced over the table (both ends kept)
    :return: Long tensor of decreasing level indices
    """
    if n_levels is None:
        n_levels = schedule.n_levels
    if isinstance(n_levels, bool) or not isinstance(n_levels, int) or not 1 <= n_levels <= schedule.n_levels:
        raise ValueError(
            f"steps (the number of noise levels visited) must be an int in [1, {schedule.n_levels}], got {n_levels!r}"
        )
    grid = th.linspace(schedule.n_levels - 1, 0, n_levels, device=schedule.alpha_bar.device)
    return th.unique(grid.round().long(), sorted=True).flip(0)


def initial_sample(
    schedule: NoiseSchedule,
    shape: tuple[int, int],
    level: int,
    init: str = "standard",
    mean: th.Tensor | None = None,
    covariance: th.Tensor | None = None,
    generator: th.Generator | None = None,
) -> th.Tensor:
    """
    Starting point ``x_K`` at the noisiest visited ``level`` (see the module docstring).

    * ``"standard"``: ``N(0, σ² I)``, exact only when ``ᾱ_K ≈ 0``;
    * ``"moment-matched"``: ``N(√ᾱ_K m, ᾱ_K C + σ²(1 − ᾱ_K) I)``.

    :param schedule: The noise schedule (gives ``ᾱ`` and ``σ``)
    :param shape: ``(N, S)``
    :param level: The noisiest level ``K`` visited
    :param init: ``"standard"`` or ``"moment-matched"``
    :param mean: ``m``, shape ``(S,)`` or ``(N, S)`` (``"moment-matched"`` only)
    :param covariance: ``C``, shape ``(S, S)``, or ``(S,)`` for a diagonal (``"moment-matched"`` only)
    :param generator: Random generator
    :return: ``x_K``, shape ``shape``
    """
    device, sigma = schedule.alpha_bar.device, schedule.noise_scale
    noise = th.randn(shape, device=device, generator=generator)
    if init == "standard":
        return sigma * noise
    if init != "moment-matched":
        raise ValueError(f"Unknown init {init!r}: expected one of {list(INITS)}")
    if mean is None or covariance is None:
        raise ValueError("init='moment-matched' needs the clean targets' mean and covariance (mean=..., covariance=...)")
    dim = shape[1]
    mean = th.as_tensor(mean, dtype=th.float32, device=device)
    covariance = th.as_tensor(covariance, dtype=th.float32, device=device)
    if covariance.shape == (dim,):
        covariance = th.diag(covariance)
    if mean.shape[-1:] != (dim,) or covariance.shape != (dim, dim):
        raise ValueError(
            f"mean must have shape ({dim},) and covariance ({dim}, {dim}) or ({dim},), got {tuple(mean.shape)} and "
            f"{tuple(covariance.shape)}"
        )
    alpha_bar = schedule.alpha_bar[level]
    # Cov(x_K) = ᾱ_K C + σ²(1 − ᾱ_K) I, positive definite since ᾱ_K < 1
    level_covariance = alpha_bar * covariance + sigma**2 * (1.0 - alpha_bar) * th.eye(dim, device=device)
    cholesky = th.linalg.cholesky(0.5 * (level_covariance + level_covariance.T))
    return alpha_bar.sqrt() * mean + noise @ cholesky.T


def tweedie_denoise(score_fn: ScoreFn, schedule: NoiseSchedule, x: th.Tensor, level: int) -> th.Tensor:
    """
    Tweedie's formula for the kernel ``N(√ᾱ s′, σ²(1 − ᾱ) I)``: ``E[s′ | s̃′] = (s̃′ + σ²(1 − ᾱ) ∇log p(s̃′)) / √ᾱ``.

    :param score_fn: The score function
    :param schedule: The noise schedule
    :param x: ``s̃′`` at ``level``, shape ``(N, S)``
    :param level: Its noise level
    :return: The denoised mean, shape ``(N, S)``
    """
    levels, alpha_bar = _level_batch(schedule, level, x.shape[0])
    variance = schedule.noise_scale**2 * (1.0 - alpha_bar)
    return (x + variance * score_fn(x, levels, alpha_bar)) / alpha_bar.sqrt()


def annealed_langevin_sample(
    score_fn: ScoreFn,
    schedule: NoiseSchedule,
    shape: tuple[int, int],
    levels: th.Tensor | Sequence[int] | None = None,
    steps_per_level: int = 2,
    step_size: float = LANGEVIN_STEP_SIZE,
    init: str = "standard",
    mean: th.Tensor | None = None,
    covariance: th.Tensor | None = None,
    denoise: bool = True,
    transport: bool = True,
    generator: th.Generator | None = None,
) -> th.Tensor:
    """
    Annealed Langevin dynamics (Song & Ermon, 2019) over the schedule's levels, from the noisiest to the least
    noisy: at each level ``k``, ``steps_per_level`` unadjusted Langevin steps on ``p_k``,

        x ← x + (η_k / 2) ∇log p_k(x) + √η_k z,    z ~ N(0, I),    η_k = c · σ² (1 − ᾱ_k),

    so the step is the constant fraction ``c`` (``step_size``) of the level's perturbation variance, as in Song &
    Ermon's ``α_i ∝ σ_i²``. For a Gaussian ``p_k`` of variance ``v ≥ σ²(1 − ᾱ_k)`` each step contracts towards the
    mean by ``1 − η_k/(2v)`` and its stationary variance is ``v / (1 − η_k/(4v))``: the default ``c = 0.5`` biases it
    by at most 14% at a level where the noise dominates (less where ``s′`` dominates, and the last level is the least
    noisy), and mixes there in a few steps. Where ``s′`` dominates (``ᾱ_k C ≫ σ²(1 − ᾱ_k)``) the chain barely moves,
    while the VP kernel rescales the signal by ``√(ᾱ_{k′}/ᾱ_k)`` from one level to the next: plain annealed
    Langevin (``transport=False``) then lags behind (on a 2-d Gaussian with VP-50 its mean is off by 11%). With
    ``transport=True`` (default) each change of level first moves ``x`` by the deterministic DDIM step
    ``x ← √ᾱ′ ŝ′ + √((1 − ᾱ′)/(1 − ᾱ)) (x − √ᾱ ŝ′)`` (``ŝ′`` Tweedie's mean), a predictor-corrector scheme in which
    the Langevin steps correct. The result is mapped to ``s′`` by Tweedie's denoised mean at the last level
    (``denoise``). Cost: ``(steps_per_level + 1)`` score evaluations per level.

    :param score_fn: ``score_fn(x, levels, alpha_bar) ≈ ∇_x log p_k(x)``
    :param schedule: The noise schedule
    :param shape: ``(N, S)``: N chains (conditions × samples, flattened) of dimension S
    :param levels: Decreasing level indices to visit (``None``: every level, see :func:`sampling_levels`)
    :param steps_per_level: Langevin steps per level
    :param step_size: The constant ``c`` (> 0)
    :param init: ``"standard"`` or ``"moment-matched"`` (see :func:`initial_sample`)
    :param mean: Clean targets' mean for ``"moment-matched"``
    :param covariance: Clean targets' covariance for ``"moment-matched"``
    :param denoise: Return ``E[s′ | x_0]`` (True) or the last Langevin iterate, a sample of ``p_0`` (False)
    :param transport: Move ``x`` between levels by a DDIM step before the Langevin steps (see above)
    :param generator: Random generator
    :return: Samples of shape ``shape``
    """
    if isinstance(steps_per_level, bool) or not isinstance(steps_per_level, int) or steps_per_level < 1:
        raise ValueError(f"steps_per_level must be an int >= 1, got {steps_per_level!r}")
    if not step_size > 0:
        raise ValueError(f"step_size must be > 0, got {step_size!r}")
    levels = _check_levels(schedule, levels)
    x = initial_sample(schedule, shape, int(levels[0]), init, mean, covariance, generator)
    previous = None
    for level in levels.tolist():
        level_batch, alpha_bar = _level_batch(schedule, level, shape[0])
        if transport and previous is not None:
            x = _ddim_move(score_fn, schedule, x, previous, level)
        previous = level
        eta = step_size * schedule.noise_scale**2 * (1.0 - alpha_bar)  # η_k = c σ²(1 − ᾱ_k)
        for _ in range(steps_per_level):
            noise = th.randn(shape, device=x.device, generator=generator)
            x = x + 0.5 * eta * score_fn(x, level_batch, alpha_bar) + eta.sqrt() * noise
    return tweedie_denoise(score_fn, schedule, x, int(levels[-1])) if denoise else x


def _ddim_move(score_fn: ScoreFn, schedule: NoiseSchedule, x: th.Tensor, level: int, next_level: int) -> th.Tensor:
    """
    Deterministic DDIM move of ``x`` from ``level`` to ``next_level``: ``x′ = √ᾱ′ ŝ′ + √(v′/v) (x − √ᾱ ŝ′)`` with
    ``ŝ′`` Tweedie's denoised mean and ``v = σ²(1 − ᾱ)`` (exact for Gaussian targets as the steps shrink).
    """
    denoised = tweedie_denoise(score_fn, schedule, x, level)
    alpha_bar, alpha_bar_next = schedule.alpha_bar[level], schedule.alpha_bar[next_level]
    ratio = ((1.0 - alpha_bar_next) / (1.0 - alpha_bar)).sqrt()
    return alpha_bar_next.sqrt() * denoised + ratio * (x - alpha_bar.sqrt() * denoised)


def ancestral_sample(
    score_fn: ScoreFn,
    schedule: NoiseSchedule,
    shape: tuple[int, int],
    levels: th.Tensor | Sequence[int] | None = None,
    init: str = "standard",
    mean: th.Tensor | None = None,
    covariance: th.Tensor | None = None,
    variance: str = "posterior",
    generator: th.Generator | None = None,
) -> th.Tensor:
    """
    Ancestral (DDPM-style) sampler for this library's σ-scaled VP kernel over the (sub)table of ``ᾱ``.

    **Derivation.** For the visited levels ``k_0 > k_1 > .. > k_n`` write ``ᾱ = ᾱ_{k_j}``, ``ᾱ′ = ᾱ_{k_{j+1}}`` and
    ``α = ᾱ/ᾱ′``. The Markov chain ``x_k = √α x_{k′} + σ√(1 − α) ε`` has the marginals of the kernel,
    ``q(x_k|s′) = N(√ᾱ s′, σ²(1 − ᾱ) I)``, since ``α σ²(1 − ᾱ′) + σ²(1 − α) = σ²(1 − ᾱ)``. Its reverse step given
    ``s′`` is Gaussian (product of the two Gaussians in ``x_{k′}``, as in DDPM with the variances scaled by σ²):

        q(x_{k′} | x_k, s′) = N(μ̃, σ² β̃ I),
        μ̃ = (√ᾱ′ (1 − α) s′ + √α (1 − ᾱ′) x_k) / (1 − ᾱ),    β̃ = (1 − ᾱ′)(1 − α) / (1 − ᾱ).

    Replacing ``s′`` by Tweedie's ``ŝ′ = (x_k + σ²(1 − ᾱ) ∇log p_k(x_k)) / √ᾱ`` gives the mean

        μ = (x_k + σ² (1 − α) ∇log p_k(x_k)) / √α,

    and the sampler draws ``x_{k′} = μ + σ√β̃ z``. The last step returns ``ŝ′`` at the least noisy level (the
    ``k′ = −1``, ``ᾱ′ = 1`` step of the same formula, whose variance is 0). Repeated ``ᾱ`` (the clipped ends of the
    2024 table) give ``α = 1``: an identity step.

    **Variance.** ``σ²β̃`` (``variance="posterior"``) is the variance given ``s′``; the reverse step's true variance adds
    ``(√ᾱ′(1 − α)/(1 − ᾱ))² Cov(s′|x_k)``, so coarse tables under-disperse: on VP-50 a 2-d Gaussian's std comes out
    7–8% low, and ``variance="forward"`` (``σ²(1 − α)``, DDPM's other choice, exact when ``s′ ~ N(0, σ²I)``) gives it
    within 1%. The two agree as the steps shrink (the 1000-level tables).

    :param score_fn: ``score_fn(x, levels, alpha_bar) ≈ ∇_x log p_k(x)``
    :param schedule: The noise schedule
    :param shape: ``(N, S)``: N chains (conditions × samples, flattened) of dimension S
    :param levels: Decreasing level indices to visit (``None``: every level, see :func:`sampling_levels`)
    :param init: ``"standard"`` or ``"moment-matched"`` (see :func:`initial_sample`)
    :param mean: Clean targets' mean for ``"moment-matched"``
    :param covariance: Clean targets' covariance for ``"moment-matched"``
    :param variance: ``"posterior"`` (``σ²β̃``) or ``"forward"`` (``σ²(1 − α)``) noise of each step
    :param generator: Random generator
    :return: Samples of ``s′``, shape ``shape``
    """
    if variance not in ("posterior", "forward"):
        raise ValueError(f"Unknown variance {variance!r}: expected 'posterior' or 'forward'")
    levels = _check_levels(schedule, levels)
    sigma2 = schedule.noise_scale**2
    x = initial_sample(schedule, shape, int(levels[0]), init, mean, covariance, generator)
    for level, next_level in zip(levels[:-1].tolist(), levels[1:].tolist(), strict=True):
        level_batch, alpha_bar = _level_batch(schedule, level, shape[0])
        alpha_bar_next = schedule.alpha_bar[next_level]
        alpha = alpha_bar / alpha_bar_next  # α = ᾱ_k / ᾱ_{k′}
        mean_step = (x + sigma2 * (1.0 - alpha) * score_fn(x, level_batch, alpha_bar)) / alpha.sqrt()
        if variance == "posterior":
            step_variance = sigma2 * (1.0 - alpha_bar_next) * (1.0 - alpha) / (1.0 - alpha_bar)  # σ² β̃
        else:
            step_variance = sigma2 * (1.0 - alpha)
        noise = th.randn(shape, device=x.device, generator=generator)
        x = mean_step + step_variance.clamp(min=0.0).sqrt() * noise
    return tweedie_denoise(score_fn, schedule, x, int(levels[-1]))


def sample(
    sampler: str,
    score_fn: ScoreFn,
    schedule: NoiseSchedule,
    shape: tuple[int, int],
    **kwargs,
) -> th.Tensor:
    """
    Dispatch to :func:`annealed_langevin_sample` (``"langevin"``) or :func:`ancestral_sample` (``"ancestral"``).

    :param sampler: ``"langevin"`` or ``"ancestral"``
    :param score_fn: The score function
    :param schedule: The noise schedule
    :param shape: ``(N, S)``
    :param kwargs: Settings of the sampler
    :return: Samples of shape ``shape``
    """
    if sampler == "langevin":
        return annealed_langevin_sample(score_fn, schedule, shape, **kwargs)
    if sampler == "ancestral":
        return ancestral_sample(score_fn, schedule, shape, **kwargs)
    raise ValueError(f"Unknown sampler {sampler!r}: expected one of {list(SAMPLERS)}")


def gaussian_mixture_score_fn(
    schedule: NoiseSchedule, weights: th.Tensor, means: th.Tensor, covariances: th.Tensor
) -> ScoreFn:
    """
    Analytic score of the perturbed law of a Gaussian mixture ``s′ ~ Σ_j w_j N(m_j, C_j)``: under the kernel,
    ``p_k = Σ_j w_j N(√ᾱ m_j, Σ_j)`` with ``Σ_j = ᾱ C_j + σ²(1 − ᾱ) I``, so

        ∇log p_k(x) = −Σ_j r_j(x) Σ_j⁻¹ (x − √ᾱ m_j),    r_j(x) ∝ w_j N(x; √ᾱ m_j, Σ_j)

    (responsibilities). A reference for testing samplers and diagnostics.

    :param schedule: The noise schedule
    :param weights: ``w``, shape ``(J,)``
    :param means: ``m_j``, shape ``(J, S)``
    :param covariances: ``C_j``, shape ``(J, S, S)``
    :return: A ``score_fn``
    """
    weights, means, covariances = (th.as_tensor(t, dtype=th.float64) for t in (weights, means, covariances))
    dim = means.shape[1]
    sigma2 = schedule.noise_scale**2

    def score_fn(x: th.Tensor, levels: th.Tensor, alpha_bar: th.Tensor) -> th.Tensor:
        a = alpha_bar.to(th.float64).view(-1, 1, 1, 1)  # (N, 1, 1, 1)
        if bool((a == a[0]).all()):
            a = a[:1]  # one level for the whole batch (as the samplers call it): one solve per component
        level_cov = a * covariances + sigma2 * (1.0 - a) * th.eye(dim, dtype=th.float64)  # (N, J, S, S)
        diff = x.to(th.float64).unsqueeze(1) - a.view(-1, 1, 1).sqrt() * means  # (N, J, S)
        precision_diff = (th.linalg.inv(level_cov) @ diff.unsqueeze(-1)).squeeze(-1)  # Σ_j⁻¹ (x − √ᾱ m_j)
        log_density = -0.5 * (diff * precision_diff).sum(-1) - 0.5 * th.linalg.slogdet(level_cov)[1] + weights.log()
        responsibilities = th.softmax(log_density, dim=1).unsqueeze(-1)
        return -(responsibilities * precision_diff).sum(1).to(x.dtype)

    return score_fn


def _check_levels(schedule: NoiseSchedule, levels: th.Tensor | Sequence[int] | None) -> th.Tensor:
    if levels is None:
        return sampling_levels(schedule)
    levels = th.as_tensor(levels, dtype=th.long, device=schedule.alpha_bar.device).flatten()
    if levels.numel() == 0 or levels.min() < 0 or levels.max() >= schedule.n_levels:
        raise ValueError(
            f"levels must be a non-empty sequence of indices in [0, {schedule.n_levels - 1}], got {levels.tolist()}"
        )
    if levels.numel() > 1 and not bool((levels[1:] < levels[:-1]).all()):
        raise ValueError(f"levels must be strictly decreasing (noisiest first), got {levels.tolist()}")
    return levels


def _level_batch(schedule: NoiseSchedule, level: int, batch_size: int) -> tuple[th.Tensor, th.Tensor]:
    """:return: ``(levels (N,), ᾱ (N, 1))`` for one level repeated over the batch"""
    levels = th.full((batch_size,), level, dtype=th.long, device=schedule.alpha_bar.device)
    return levels, schedule.alpha_bar[levels].unsqueeze(-1)
