"""Fits of D3, D2 and D1 with honest uncertainty for strongly autocorrelated samples.

The samples are 260 Hz records of motion below 1 Hz, so neighbouring residuals are nearly
equal and ordinary least-squares standard errors are far too small. The intervals here are
HAC (Newey–West, Bartlett kernel) with the lag taken from the residuals' own autocorrelation,
and the effective sample size says how many independent samples the record is worth.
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
    n_eff: float
    hac_maxlags: int
    residual_quantiles: tuple[float, float]

    def to_dict(self) -> dict:
        return {
            **self.coefficients,
            "r2": self.r2,
            "rmse": self.rmse,
            "n": self.n,
            "n_eff": self.n_eff,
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


def hac_lag(residuals: np.ndarray, *, max_fraction: float = 0.25) -> int:
    """The lag after which the residuals' autocorrelation is no longer significant.

    The first lag whose |ACF| falls below the 95 % white-noise band ``1.96/√n``, capped
    at ``max_fraction`` of the record.
    """
    n = residuals.size
    cap = max(1, int(max_fraction * n))
    rho = acf(residuals, cap)
    band = 1.96 / np.sqrt(n)
    below = np.flatnonzero(np.abs(rho[1:]) < band)
    return int(below[0] + 1) if below.size else cap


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
    lag = hac_lag(ols.resid)
    hac = sm.OLS(y, X).fit(cov_type="HAC", cov_kwds={"maxlags": lag, "use_correction": True})
    names = spec.names
    ci = hac.conf_int(0.05)
    ci_ols = ols.conf_int(0.05)
    return Fit(
        model=spec.name,
        coefficients=dict(zip(names, map(float, hac.params), strict=True)),
        ci95={n: (float(a), float(b)) for n, (a, b) in zip(names, ci, strict=True)},
        ci95_ols={n: (float(a), float(b)) for n, (a, b) in zip(names, ci_ols, strict=True)},
        se=dict(zip(names, map(float, hac.bse), strict=True)),
        r2=float(ols.rsquared),
        rmse=float(np.sqrt(np.mean(ols.resid**2))),
        n=int(y.size),
        n_eff=effective_n(ols.resid, lag),
        hac_maxlags=lag,
        residual_quantiles=(float(np.quantile(ols.resid, 0.025)), float(np.quantile(ols.resid, 0.975))),
    )
