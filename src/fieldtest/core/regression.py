"""Fits of D3, D2 and D1 with honest uncertainty for strongly autocorrelated samples.

The samples are 260 Hz records of motion below 1 Hz, so neighbouring residuals are nearly
equal and ordinary least-squares standard errors are far too small. The intervals here are
HAC (Newey–West, Bartlett kernel), with the bandwidth from Andrews' (1991) automatic rule on
the autocorrelation of x·residual, and t quantiles on each coefficient's own effective
sample size ``n·(se_OLS/se_HAC)²``: how many independent samples the record is worth *for
that coefficient*.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace

import numpy as np

from fieldtest.core.blocks import LaggedProducts, quantile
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
    #: ∂coefficient/∂(clock offset), per second the posture is moved later (:func:`clock_sensitivity`)
    clock_sensitivity: dict[str, float] | None = None
    #: the standard error the clock offset's own uncertainty gives each coefficient, when it is known
    se_clock: dict[str, float] | None = None

    def with_clock(self, sensitivity: dict[str, float], offset_se_s: float | None,
                   offset_se_dof: float | None = None) -> Fit:
        """This fit with the clock offset's uncertainty added to its intervals.

        The offset's standard error moves each coefficient by ``|∂β/∂offset|·offset_se``,
        independently of the residual noise that HAC measures; the two add in quadrature. The
        t quantile takes the Welch–Satterthwaite degrees of freedom of that sum, from the
        coefficient's ``n_eff − k`` and the offset's ``offset_se_dof`` (a map resting on a few
        correlation windows has few; None counts as many). Without a known offset uncertainty
        the intervals stay HAC's, and ``se_clock`` is None.
        """
        if offset_se_s is None:
            return replace(self, clock_sensitivity=dict(sensitivity))
        se_clock = {k: abs(sensitivity[k]) * offset_se_s for k in self.se}
        k = len(self.se)
        dof_clock = np.inf if offset_se_dof is None else float(offset_se_dof)
        ci95 = {}
        for name, p in self.coefficients.items():
            hac, clock = self.se[name], se_clock[name]
            dof_hac = max(self.n_eff[name] - k, 1.0)
            total = hac**2 + clock**2
            dof = total**2 / (hac**4 / dof_hac + clock**4 / dof_clock) if total > 0 else dof_hac
            half = float(_t95(dof)) * float(np.sqrt(total))
            ci95[name] = (float(p - half), float(p + half))
        return replace(self, clock_sensitivity=dict(sensitivity), se_clock=se_clock, ci95=ci95)

    def widening(self) -> dict[str, float]:
        """How much wider each ``ci95`` is than HAC's alone would be (0 without the clock)."""
        k = len(self.se)
        return {name: (hi - lo) / 2 / (float(_t95(self.n_eff[name] - k)) * self.se[name]) - 1.0
                for name, (lo, hi) in self.ci95.items()}

    @property
    def se_total(self) -> dict[str, float]:
        """The standard error each interval rests on: HAC's and the clock's in quadrature."""
        if self.se_clock is None:
            return dict(self.se)
        return {k: float(np.hypot(v, self.se_clock[k])) for k, v in self.se.items()}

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
            "se_clock": self.se_clock,
            "se": self.se_total,
            "clock_sensitivity_per_s": self.clock_sensitivity,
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
    terms = []
    for column in np.asarray(X, dtype=float).T:
        z = column * residuals
        z = z - z.mean()
        denom = float(np.dot(z[:-1], z[:-1]))
        if denom == 0.0:
            continue
        rho = float(np.clip(np.dot(z[1:], z[:-1]) / denom, -0.99, 0.99))
        s4 = float(np.mean((z[1:] - rho * z[:-1]) ** 2)) ** 2
        terms.append((rho, s4))
    return _bandwidth(terms, n)


class HacSums:
    """Newey–West's long-run covariance of scores (n × k) given in consecutive chunks.

    ``Γ₀ + Σ_l w_l (Γ_l + Γ_lᵀ)`` with ``Γ_l = Σ_t u_{t+l} u_tᵀ`` and ``w_l = 1 − l/(L+1)``, as
    statsmodels' ``S_hac_simple``. A chunk's new pairs are those of the chunk with the last L
    rows of the chunks before (carried), less those that lie wholly in the carried rows (their
    later sample was in a chunk before). The lagged products of every pair of columns come
    from one FFT per column and one inverse FFT per pair ``i ≤ j`` (its positive lags give
    ``Γ_l[j, i]``, its negative ones ``Γ_l[i, j]``), so a chunk costs ``k`` FFTs and
    ``k(k+1)/2`` inverse ones, and the memory is that of a chunk: an hour at 260 Hz takes
    hundreds of lags.
    """

    def __init__(self, k: int, maxlags: int) -> None:
        self.k, self.maxlags = k, maxlags
        self.gamma = np.zeros((maxlags + 1, k, k))  # gamma[l, i, j] = Σ u_i[t + l] u_j[t]
        self._tail = np.empty((0, k))

    def add(self, scores: np.ndarray) -> None:
        c = np.asarray(scores, dtype=float)
        if c.shape[0] == 0:
            return
        ext = np.vstack([self._tail, c])
        self._add_pairs(ext, +1)
        if self._tail.shape[0]:
            self._add_pairs(self._tail, -1)
        L = self.maxlags
        self._tail = ext[-L:] if L else ext[:0]

    def _add_pairs(self, x: np.ndarray, sign: int) -> None:
        """``sign`` · ``Σ_t x_i[t + l] x_j[t]`` into ``gamma[l, i, j]``, for the lags ``x`` reaches."""
        from scipy import fft as sp_fft

        n = x.shape[0]
        lags = np.arange(min(self.maxlags, n - 1) + 1)
        size = sp_fft.next_fast_len(n + lags[-1], real=True)  # long enough that no lag wraps onto another
        X = sp_fft.rfft(x, n=size, axis=0)
        for i in range(self.k):  # one column at a time: the memory of k, not k², inverse FFTs
            # corr[s, j - i] = Σ_p x_i[p] x_j[p + s]: at s = l it is Γ_l[j, i], at s = −l (wrapped) Γ_l[i, j]
            corr = sp_fft.irfft(np.conj(X[:, i, None]) * X[:, i:], n=size, axis=0)
            self.gamma[lags, i:, i] += sign * corr[lags]
            self.gamma[lags, i, i + 1:] += sign * corr[-lags % size, 1:]  # j = i: the same sums, added once

    def sigma(self) -> np.ndarray:
        L = self.maxlags
        w = 1.0 - np.arange(1, L + 1) / (L + 1)
        lagged = np.tensordot(w, self.gamma[1:], axes=1)
        return self.gamma[0] + lagged + lagged.T


def hac_sigma(scores: np.ndarray, maxlags: int, *, chunk: int = 1 << 18) -> np.ndarray:
    """:class:`HacSums` of the scores of a whole record (n × k)."""
    sums = HacSums(scores.shape[1], maxlags)
    for a in range(0, scores.shape[0], chunk):
        sums.add(scores[a:a + chunk])
    return sums.sigma()


def effective_n(residuals: np.ndarray, maxlags: int) -> float:
    """``n / (1 + 2 Σ w_k ρ_k)`` with Bartlett weights ``w_k = 1 − k/(L+1)`` up to lag L."""
    n = residuals.size
    rho = acf(residuals, maxlags)[1:]
    w = 1.0 - np.arange(1, maxlags + 1) / (maxlags + 1)
    denom = 1.0 + 2.0 * float(np.sum(w * rho))
    return float(np.clip(n / max(denom, 1e-12), 1.0, n))


Chunks = Callable[[], Iterable[tuple[dict[str, np.ndarray], np.ndarray]]]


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
    size = np.size(D)
    chunk = 1 << 18

    def chunks():
        for a in range(0, size, chunk):
            yield {r: np.asarray(columns[r])[a:a + chunk] for r in spec.regressors}, np.asarray(D)[a:a + chunk]

    return fit_model_chunks(spec, chunks)


def fit_model_chunks(spec: ModelSpec, chunks: Chunks) -> Fit:
    """:func:`fit_model` of samples given as consecutive chunks (``chunks()`` is called once per pass).

    Memory is that of a chunk whatever the record's length. The least squares are a QR
    factorisation updated chunk by chunk (as stable as a QR of the whole design), the HAC
    sums and the residuals' autocovariances are lagged products carried across chunks, and
    the residual quantiles are exact order statistics. The intervals are those of
    statsmodels' OLS with Newey–West covariance (tested to 1e-9).
    """
    from scipy import linalg, stats

    names, k = spec.names, len(spec.names)
    R, n, y_sum = None, 0, 0.0
    lo = np.full(len(spec.regressors), np.inf)
    hi = -lo
    for cols, y in chunks():  # pass 1: the least squares
        X = spec.design(cols)
        if y.size:
            lo, hi = np.minimum(lo, X[:, :-1].min(axis=0)), np.maximum(hi, X[:, :-1].max(axis=0))
        A = np.column_stack([X, y])
        R = linalg.qr(A if R is None else np.vstack([R, A]), mode="r", check_finite=False)[0][: k + 1]
        n += y.size
        y_sum += float(y.sum())
    if n < 10 * k:
        raise SignalError(f"{spec.name} needs at least {10 * k} samples; {n} are valid")
    for name, a, b in zip(spec.regressors, lo, hi, strict=True):
        if a == b:
            raise SignalError(f"{spec.name}: regressor {name} is constant (a dead channel?)")
    Rx = R[:k, :k]
    beta = linalg.solve_triangular(Rx, R[:k, k])
    r_inv = linalg.solve_triangular(Rx, np.eye(k))
    bread = r_inv @ r_inv.T  # (X'X)^-1

    y_mean = y_sum / n
    ssr = tss = 0.0
    z_sum, z_sq, z_lag = np.zeros(k), np.zeros(k), np.zeros(k)
    z_first = z_last = None
    for cols, y in chunks():  # pass 2: the residuals, and the persistence of x·u for Andrews' bandwidth
        X = spec.design(cols)
        u = y - X @ beta
        ssr += float(u @ u)
        tss += float(((y - y_mean) ** 2).sum())
        z = X * u[:, None]
        if z.shape[0] == 0:
            continue
        if z_last is not None:
            z_lag += z_last * z[0]
        z_first = z[0] if z_first is None else z_first
        z_sum += z.sum(axis=0)
        z_sq += (z * z).sum(axis=0)
        z_lag += (z[1:] * z[:-1]).sum(axis=0)
        z_last = z[-1]
    lag = _andrews(n, z_sum, z_sq, z_lag, z_first, z_last)

    hac, resid = HacSums(k, lag), LaggedProducts(lag)
    for cols, y in chunks():  # pass 3: the HAC sums and the residuals' autocovariances
        X = spec.design(cols)
        u = y - X @ beta
        hac.add(X * u[:, None])
        resid.add(u, u)
    w = 1.0 - np.arange(1, lag + 1) / (lag + 1)
    cov = bread @ hac.sigma() @ bread * (n / (n - k))  # statsmodels' small-sample correction n/(n−k)
    acov = resid.covariances()[lag:]
    rho = acov[1:] / acov[0]
    n_eff_residual = float(np.clip(n / max(1.0 + 2.0 * float(np.sum(w * rho)), 1e-12), 1.0, n))

    def residuals():
        for cols, y in chunks():
            yield y - spec.design(cols) @ beta

    se_hac = np.sqrt(np.diag(cov))
    bse = np.sqrt(np.diag(bread) * ssr / (n - k))
    # each coefficient's effective n: the sample count that would give OLS its HAC variance
    n_eff = np.clip(n * (bse / se_hac) ** 2, 1.0, float(n))
    t = _t95(n_eff - k)
    t_ols = stats.t.isf(0.025, n - k)
    return Fit(
        model=spec.name,
        coefficients=dict(zip(names, map(float, beta), strict=True)),
        ci95={m: (float(p - q * e), float(p + q * e)) for m, p, q, e in zip(names, beta, t, se_hac, strict=True)},
        ci95_ols={m: (float(p - t_ols * e), float(p + t_ols * e)) for m, p, e in zip(names, beta, bse, strict=True)},
        se=dict(zip(names, map(float, se_hac), strict=True)),
        r2=float(1.0 - ssr / tss),
        rmse=float(np.sqrt(ssr / n)),
        n=int(n),
        n_eff=dict(zip(names, map(float, n_eff), strict=True)),
        n_eff_residual=n_eff_residual,
        hac_maxlags=lag,
        residual_quantiles=(quantile(residuals, 0.025), quantile(residuals, 0.975)),
    )


def _t95(dof):
    """The two-sided 95 % t quantile on ``dof`` degrees of freedom (at least one)."""
    from scipy import stats

    return stats.t.isf(0.025, np.maximum(np.asarray(dof, dtype=float), 1.0))


def clock_sensitivity(spec: ModelSpec, chunks: Chunks, coefficients: dict[str, float],
                      rates: dict[str, str]) -> dict[str, float]:
    """How each least-squares coefficient moves per second the clock offset grows: ``∂β/∂offset``.

    A larger offset puts the posture sample of ``t − δ`` at wheelset time ``t``, so the moved
    regressors become ``X − δ·Ẋ`` to first order. Differentiating ``β = (XᵀX)⁻¹Xᵀy`` gives
    ``∂β/∂δ = (XᵀX)⁻¹(XᵀẊβ − Ẋᵀr)`` with ``r = y − Xβ``. ``chunks()`` gives the samples as
    for :func:`fit_model_chunks`; ``rates`` names, for each regressor on the posture clock,
    the column of its time derivative (per s). The others (on the wheelset clock) do not move.
    """
    k = len(spec.names)
    beta = np.array([coefficients[c] for c in spec.names])
    gram, cross, grad = np.zeros((k, k)), np.zeros((k, k)), np.zeros(k)
    for cols, y in chunks():
        X = spec.design(cols)
        Xd = np.zeros_like(X)
        for i, r in enumerate(spec.regressors):
            if r in rates:
                Xd[:, i] = cols[rates[r]]
        gram += X.T @ X
        cross += X.T @ Xd
        grad += Xd.T @ (y - X @ beta)
    return dict(zip(spec.names, map(float, np.linalg.solve(gram, cross @ beta - grad)), strict=True))


def _andrews(n: int, z_sum, z_sq, z_lag, z_first, z_last) -> int:
    """:func:`andrews_lag` from the sums of each column of x·u: Σz, Σz², Σz_t·z_{t−1}, and its first and last."""
    terms = []
    for s, sq, lagged, first, last in zip(z_sum, z_sq, z_lag, z_first, z_last, strict=True):
        mu = s / n
        # the demeaned sums over t = 1..n−1 (z_t) and t = 0..n−2 (z_{t−1})
        prev_sq = (sq - last * last) - 2 * mu * (s - last) + (n - 1) * mu * mu
        cur_sq = (sq - first * first) - 2 * mu * (s - first) + (n - 1) * mu * mu
        cross = lagged - mu * ((s - first) + (s - last)) + (n - 1) * mu * mu
        if prev_sq <= 0.0:
            continue
        rho = float(np.clip(cross / prev_sq, -0.99, 0.99))
        s4 = float((cur_sq - 2 * rho * cross + rho * rho * prev_sq) / (n - 1)) ** 2
        terms.append((rho, s4))
    return _bandwidth(terms, n)


def _bandwidth(terms: list[tuple[float, float]], n: int) -> int:
    """Andrews' Bartlett bandwidth from each column's AR(1) ``(ρ, σ⁴)``, rounded up, within 1..n/4."""
    num = sum(4.0 * rho**2 * s4 / ((1.0 - rho) ** 6 * (1.0 + rho) ** 2) for rho, s4 in terms)
    den = sum(s4 / (1.0 - rho) ** 4 for rho, s4 in terms)
    if den == 0.0:
        return 1
    bandwidth = 1.1447 * (num / den * n) ** (1.0 / 3.0)
    return int(np.clip(np.ceil(bandwidth), 1, max(1, n // 4)))
