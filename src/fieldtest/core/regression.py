"""Fits of D3, D2 and D1 with honest uncertainty for strongly autocorrelated samples.

The samples are 260 Hz records of motion below 1 Hz, so neighbouring residuals are nearly
equal and ordinary least-squares standard errors are far too small. The intervals here are
HAC (Newey–West, Bartlett kernel), with the bandwidth from Andrews' (1991) automatic rule on
the autocorrelation of x·residual, and t quantiles on each coefficient's own effective
sample size ``n·(se_OLS/se_HAC)²``: how many independent samples the record is worth *for
that coefficient*.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fieldtest.core.models import ModelSpec
from fieldtest.errors import SignalError


@dataclass(frozen=True)
class Fit:
    """One fitted model."""

    model: str
    coefficients: dict[str, float]
    ci95: dict[str, tuple[float, float]]
    ci95_ols: dict[str, tuple[float, float]]
    se: dict[str, float]
    r2: float
    rmse: float
    n: int
    n_eff: dict[str, float]
    n_eff_residual: float
    hac_maxlags: int
    residual_quantiles: tuple[float, float]

    def to_dict(self) -> dict:
        return {
            **self.coefficients,
            "r2": self.r2,
            "rmse": self.rmse,
            "n": self.n,
            "n_eff": self.n_eff,
            "n_eff_residual": self.n_eff_residual,
            "ci95": {k: list(v) for k, v in self.ci95.items()},
            "ci95_ols": {k: list(v) for k, v in self.ci95_ols.items()},
            "se_hac": self.se,
            "hac_maxlags": self.hac_maxlags,
            "residual_q025_q975": list(self.residual_quantiles),
        }


def acf(x: np.ndarray, max_lag: int) -> np.ndarray:
    """Sample autocorrelation at lags 0..max_lag (FFT based)."""
    from statsmodels.tsa.stattools import acf as sm_acf

    return np.asarray(sm_acf(np.asarray(x, dtype=float), nlags=max_lag, fft=True))


def andrews_lag(X: np.ndarray, residuals: np.ndarray) -> int:
    """HAC lag from Andrews' (1991) automatic bandwidth for the Bartlett kernel, AR(1) plug-in.

    Each column of ``X`` times the residual is fitted an AR(1) (ρ_a, σ²_a), and
    ``α = Σ 4ρ²σ⁴/((1−ρ)⁶(1+ρ)²) / Σ σ⁴/(1−ρ)⁴``; the bandwidth is ``1.1447·(α n)^(1/3)``,
    rounded up. It grows with the persistence of x·u, which is what the variance of the
    coefficients depends on; a lag read off the residuals alone ignores the regressors.
    ρ is capped at ±0.99 (as is usual) and the lag at a quarter of the record.
    """
    n = residuals.size
    num = den = 0.0
    for column in np.asarray(X, dtype=float).T:
        z = column * residuals
        z = z - z.mean()
        denom = float(np.dot(z[:-1], z[:-1]))
        if denom == 0.0:
            continue
        rho = float(np.clip(np.dot(z[1:], z[:-1]) / denom, -0.99, 0.99))
        s4 = float(np.mean((z[1:] - rho * z[:-1]) ** 2)) ** 2
        num += 4.0 * rho**2 * s4 / ((1.0 - rho) ** 6 * (1.0 + rho) ** 2)
        den += s4 / (1.0 - rho) ** 4
    if den == 0.0:
        return 1
    bandwidth = 1.1447 * (num / den * n) ** (1.0 / 3.0)
    return int(np.clip(np.ceil(bandwidth), 1, max(1, n // 4)))


def hac_sigma(scores: np.ndarray, maxlags: int) -> np.ndarray:
    """Newey–West's long-run covariance of ``scores`` (n × k): Bartlett weights up to ``maxlags``.

    ``Γ₀ + Σ_l w_l (Γ_l + Γ_lᵀ)`` with ``Γ_l = Σ_t u_{t+l} u_tᵀ`` and ``w_l = 1 − l/(L+1)``, as
    statsmodels' ``S_hac_simple``; the lagged cross-products come from FFT cross-correlations
    (one per pair of columns, both signs of the lag at once), so the cost is ``k² n log n``
    instead of ``k² n L``: an hour at 260 Hz takes hundreds of lags.
    """
    from scipy import fft

    n, k = scores.shape
    nfft = fft.next_fast_len(n + maxlags, real=True)
    spectra = fft.rfft(scores, n=nfft, axis=0)
    w = 1.0 - np.arange(1, maxlags + 1) / (maxlags + 1)
    sigma = np.empty((k, k))
    for i in range(k):
        for j in range(i, k):
            c = fft.irfft(spectra[:, i] * np.conj(spectra[:, j]), n=nfft)
            # c[l] = Σ u_i[t+l] u_j[t]; c[-l] = Σ u_j[t+l] u_i[t]
            sigma[i, j] = sigma[j, i] = c[0] + float(np.dot(w, c[1:maxlags + 1] + c[:-maxlags - 1:-1]))
    return sigma


def effective_n(residuals: np.ndarray, maxlags: int) -> float:
    """``n / (1 + 2 Σ w_k ρ_k)`` with Bartlett weights ``w_k = 1 − k/(L+1)`` up to lag L."""
    n = residuals.size
    rho = acf(residuals, maxlags)[1:]
    w = 1.0 - np.arange(1, maxlags + 1) / (maxlags + 1)
    denom = 1.0 + 2.0 * float(np.sum(w * rho))
    return float(np.clip(n / max(denom, 1e-12), 1.0, n))


def fit_model(spec: ModelSpec, columns: dict[str, np.ndarray], D: np.ndarray) -> Fit:
    """OLS of D on the model's regressors, with HAC intervals.

    Parameters
    ----------
    spec
        The model (D3, D2 or D1).
    columns
        Regressors by internal column name; only finite, valid samples, uniformly spaced.
    D
        Overturning coefficient at the same samples.

    Raises
    ------
    SignalError
        Fewer samples than ten per coefficient, or a constant regressor.
    """
    import statsmodels.api as sm

    X = spec.design(columns)
    y = np.asarray(D, dtype=float)
    k = X.shape[1]
    if y.size < 10 * k:
        raise SignalError(f"{spec.name} needs at least {10 * k} samples; {y.size} are valid")
    for name, col in zip(spec.regressors, X.T, strict=False):
        if np.ptp(col) == 0:
            raise SignalError(f"{spec.name}: regressor {name} is constant (a dead channel?)")
    ols = sm.OLS(y, X).fit()
    lag = andrews_lag(X, ols.resid)
    # the HAC sandwich with statsmodels' small-sample correction n/(n−k)
    bread = np.asarray(ols.normalized_cov_params)
    cov = bread @ hac_sigma(X * ols.resid[:, None], lag) @ bread * (y.size / (y.size - k))
    names = spec.names
    from scipy import stats

    se_hac = np.sqrt(np.diag(cov))
    # each coefficient's effective n: the sample count that would give OLS its HAC variance
    n_eff = np.clip(y.size * (np.asarray(ols.bse) / se_hac) ** 2, 1.0, float(y.size))
    t = stats.t.isf(0.025, np.maximum(n_eff - k, 1.0))
    params = np.asarray(ols.params, dtype=float)
    ci_ols = ols.conf_int(0.05)
    return Fit(
        model=spec.name,
        coefficients=dict(zip(names, map(float, params), strict=True)),
        ci95={n: (float(p - q * e), float(p + q * e)) for n, p, q, e in zip(names, params, t, se_hac, strict=True)},
        ci95_ols={n: (float(a), float(b)) for n, (a, b) in zip(names, ci_ols, strict=True)},
        se=dict(zip(names, map(float, se_hac), strict=True)),
        r2=float(ols.rsquared),
        rmse=float(np.sqrt(np.mean(ols.resid**2))),
        n=int(y.size),
        n_eff=dict(zip(names, map(float, n_eff), strict=True)),
        n_eff_residual=effective_n(ols.resid, lag),
        hac_maxlags=lag,
        residual_quantiles=(float(np.quantile(ols.resid, 0.025)), float(np.quantile(ols.resid, 0.975))),
    )
