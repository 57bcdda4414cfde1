"""Pooled intervals that cover when the runs truly differ (known answers, seeded)."""

from __future__ import annotations

import numpy as np
import pytest

from fieldtest.core.pooling import pool


@pytest.mark.parametrize(("k", "tau"), [(3, 0.02), (5, 0.02), (5, 0.04), (8, 0.01)])
def test_hksj_interval_covers_with_heterogeneous_runs(k, tau):
    rng = np.random.default_rng(k * 100 + int(tau * 1000))
    trials, hits, normal_hits = 600, 0, 0
    for _ in range(trials):
        se = rng.uniform(0.5, 1.5, k) * 0.01
        est = 0.13 + rng.normal(0.0, tau, k) + rng.normal(0.0, se)
        res = pool(est, se)
        lo, hi = res["ci95"]
        hits += lo <= 0.13 <= hi
        half = 1.959963984540054 * np.sqrt(1 / np.sum(1 / (se**2 + res["tau2"])))
        normal_hits += res["estimate"] - half <= 0.13 <= res["estimate"] + half
    coverage = hits / trials
    # binomial 95 % band around 0.95 for 600 trials is ±0.018; the plain normal interval falls short
    assert coverage >= 0.92, coverage
    assert coverage > normal_hits / trials


def test_agreeing_runs_agree_and_differing_runs_do_not():
    se = np.full(6, 0.005)
    same = pool(0.13 + np.array([0.001, -0.002, 0.0, 0.003, -0.001, 0.001]), se)
    apart = pool(np.array([0.10, 0.16, 0.12, 0.18, 0.09, 0.15]), se)
    assert same["agree"] is True and apart["agree"] is False
    assert apart["ci95"][1] - apart["ci95"][0] > 5 * (same["ci95"][1] - same["ci95"][0])


def test_one_run_keeps_its_own_interval():
    res = pool(np.array([0.13]), np.array([0.01]))
    assert res["ci95"] == pytest.approx([0.13 - 0.0196, 0.13 + 0.0196], abs=1e-4) and res["agree"] is None


def test_runs_that_agree_exactly_pool_without_a_warning():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # statsmodels' I² divides by Q = 0 here
        got = pool(np.array([0.125, 0.125]), np.array([2.0**-14, 2.0**-14]))
    assert got["i2"] == 0.0 and got["tau2"] == 0.0 and got["estimate"] == 0.125
