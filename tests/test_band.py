"""The level-dependent prediction band holds at the peaks, where a constant one does not (known answers)."""

from __future__ import annotations

import numpy as np
import pytest

from fieldtest.core.band import Band, calibrate, coefficient_sd, coverage_at_peaks


def _heteroscedastic(rng, n):
    """D̂ mostly quiet with rare large excursions; the residual spread grows with |D̂| (as at real peaks)."""
    d_hat = 0.1 * rng.standard_normal(n) + np.where(rng.random(n) < 0.02, rng.uniform(0.4, 0.8, n), 0.0)
    resid = rng.standard_normal(n) * (0.01 + 0.08 * np.abs(d_hat))
    return d_hat, resid


def test_band_covers_the_largest_values_where_a_constant_band_fails():
    rng = np.random.default_rng(0)
    d_hat, resid = _heteroscedastic(rng, 200_000)
    band = calibrate(d_hat, resid)
    test_hat, test_resid = _heteroscedastic(np.random.default_rng(1), 200_000)
    D = test_hat + test_resid
    top = np.argsort(-np.abs(test_hat))[:500]  # the peaks
    lo, hi = band.limits(test_hat)
    inside = (D >= lo) & (D <= hi)
    const_lo, const_hi = test_hat + np.quantile(resid, 0.025), test_hat + np.quantile(resid, 0.975)
    const_inside = (D >= const_lo) & (D <= const_hi)
    assert inside.mean() == pytest.approx(0.95, abs=0.01)
    assert inside[top].mean() >= 0.9
    assert const_inside[top].mean() < 0.7


def test_exceedance_probability_follows_the_residuals():
    rng = np.random.default_rng(2)
    d_hat, resid = _heteroscedastic(rng, 100_000)
    band = calibrate(d_hat, resid)
    assert band.p_exceed(0.3, 0.8) < 0.01
    assert band.p_exceed(0.8, 0.8) == pytest.approx(0.5, abs=0.1)  # at the limit: a coin toss
    assert band.p_exceed(1.0, 0.8) > 0.9


def test_band_survives_json_and_adds_coefficient_uncertainty():
    import json

    rng = np.random.default_rng(3)
    band = calibrate(*_heteroscedastic(rng, 50_000))
    again = Band.from_dict(json.loads(json.dumps(band.to_dict(), allow_nan=True).replace("Infinity", "null")))
    x = np.array([0.0, 0.3, 0.9])
    np.testing.assert_allclose(again.limits(x)[1], band.limits(x)[1])
    sd = coefficient_sd({"C_per_deg": np.array([0.0, 2.0, 4.0])}, {"C_per_deg": 0.01, "j": 0.002})
    np.testing.assert_allclose(sd, np.sqrt(np.array([0.0, 0.02, 0.04]) ** 2 + 0.002**2))
    assert np.all(band.limits(x, sd)[1] - x > band.limits(x)[1] - x)
    assert coverage_at_peaks(np.array([0.5, 0.9]), np.array([0.4, 0.5]), np.array([0.6, 0.8]), np.array([0, 1])) == 0.5
