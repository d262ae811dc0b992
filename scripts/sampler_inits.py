"""
Measure the samplers' starts (``init="standard"`` vs ``"moment-matched"``) on laws with analytic perturbed scores.

For a 2-d Gaussian and a two-component Gaussian mixture (the laws of ``tests/test_sampling.py``), the exact score of each
perturbed law ``p_k`` drives the Langevin and ancestral samplers of :mod:`sb3_diffrep.common.sampling` on VP-50 (σ = 1,
reaches ᾱ ≈ 0) and on the 2024 beta_cdf-1000 table (σ = 0.449, ᾱ ∈ [0.391, 0.967]); prints the one-sample KS statistic
(largest over the coordinates) and the sample mean and std against the true ones, at fixed seeds.

    python scripts/sampler_inits.py [--samples 2000]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import tests.test_sampling as cases


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument("--samples", type=int, default=2000)
    args = parser.parse_args()
    cases.N_SAMPLES = args.samples
    print(f"{'schedule':9s} {'law':9s} {'sampler':10s} {'init':15s} {'KS':>6s}  mean (true) / std (true)")
    for schedule in ("vp", "beta_cdf"):
        for law in cases.LAWS:
            mean, covariance = cases._moments(cases.LAWS[law])
            for sampler in ("langevin", "ancestral"):
                for init in ("standard", "moment-matched"):
                    samples, ks = cases._run(sampler, schedule, law, init)
                    print(
                        f"{schedule:9s} {law:9s} {sampler:10s} {init:15s} {ks:6.3f}  {np.round(samples.mean(0), 3)} "
                        f"({np.round(mean, 3)}) / {np.round(samples.std(0), 3)} ({np.round(np.sqrt(np.diag(covariance)), 3)})"
                    )


if __name__ == "__main__":
    main()
