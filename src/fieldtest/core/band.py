"""The prediction band of D̂ = C·θ + E·y + j: a residual spread that depends on the level of D̂.

A constant ±band from all residuals is dominated by the many quiet samples. At the peaks,
where a prediction matters, the residuals are larger (the posture lags the wheel forces, and
the linear model bends least well there), so a constant band holds most samples and few
peaks. Here the calibration residuals are binned by |D̂| (edges at quantiles of |D̂|, finer
towards the top), each bin keeps its own 2.5 % and 97.5 % residual quantiles, and the
pooled coefficients' own uncertainty is added in quadrature. Each exceedance of a limit
then carries the probability that D itself exceeds it, from the bin's residuals.

The residual at a peak of D is not a sample like any other: a peak is where D is highest,
so D − D̂ there leans up, the more so the larger the peak. So the calibration also takes the
residuals at each calibration run's largest peaks of |D| (ten, at least 3 s apart), and
every bin at the levels where those peaks' D̂ lie is widened to their quantiles.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Quantiles of |D̂| that bound the bins: finer toward the top, where the peaks are.
BIN_QUANTILES = (0.0, 0.5, 0.75, 0.9, 0.95, 0.98, 0.995, 1.0)
_Z975 = 1.959963984540054


@dataclass(frozen=True)
class Band:
    """Residual quantiles of D − D̂ in bins of |D̂|, and the residuals themselves for probabilities."""

    edges: np.ndarray  # |D̂| bin edges, increasing; the first is 0 and the last +inf in use
    q025: np.ndarray
    q975: np.ndarray
    residuals: list[np.ndarray]  # sorted residuals of each bin (subsampled for storage)

    def bin_of(self, d_hat: np.ndarray) -> np.ndarray:
        return np.clip(np.searchsorted(self.edges, np.abs(d_hat), side="right") - 1, 0, len(self.q025) - 1)

    def limits(self, d_hat: np.ndarray, coef_sd: np.ndarray | float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper edge of the band around ``d_hat``; ``coef_sd`` is D̂'s own standard deviation."""
        k = self.bin_of(d_hat)
        extra = (_Z975 * np.asarray(coef_sd, dtype=float)) ** 2
        lo = d_hat - np.sqrt(np.minimum(self.q025[k], 0.0) ** 2 + extra)
        hi = d_hat + np.sqrt(np.maximum(self.q975[k], 0.0) ** 2 + extra)
        return lo, hi

    def p_exceed(self, d_hat: float, limit: float) -> float:
        """P(|D| > limit) given D̂, from the residuals of D̂'s bin (D keeps the sign of D̂)."""
        r = self.residuals[int(self.bin_of(np.asarray([d_hat]))[0])]
        if r.size == 0:
            return float("nan")
        d = d_hat + r
        return float(np.mean(np.abs(d) > limit))

    def to_dict(self) -> dict:
        return {"abs_D_hat_edges": [float(e) for e in self.edges], "q025": self.q025.tolist(),
                "q975": self.q975.tolist(), "residuals": [r.tolist() for r in self.residuals]}

    @classmethod
    def from_dict(cls, doc: dict) -> Band:
        # JSON has no infinity: the open top edge comes back as null
        edges = np.asarray([np.inf if e is None else e for e in doc["abs_D_hat_edges"]], dtype=float)
        return cls(edges, np.asarray(doc["q025"], dtype=float),
                   np.asarray(doc["q975"], dtype=float), [np.asarray(r, dtype=float) for r in doc["residuals"]])


def calibrate(d_hat: np.ndarray, residuals: np.ndarray, *, at_peaks: np.ndarray | None = None,
              min_per_bin: int = 200, min_peaks: int = 20, keep: int = 400) -> Band:
    """The band from calibration samples: D̂ and D − D̂ where both are valid.

    Bins with fewer than ``min_per_bin`` samples are merged into the bin below, so the top
    bin's quantiles rest on enough samples. ``at_peaks`` marks the samples at the calibration
    runs' largest peaks of |D|; with at least ``min_peaks`` of them, every bin above the
    lower quartile of their |D̂| widens to their residuals' quantiles. ``keep`` residuals per
    bin (evenly spaced in rank) are kept for exceedance probabilities.
    """
    d_hat, residuals = np.asarray(d_hat, dtype=float), np.asarray(residuals, dtype=float)
    peaks = np.zeros(d_hat.size, dtype=bool) if at_peaks is None else np.asarray(at_peaks, dtype=bool)
    a = np.abs(d_hat)
    edges = list(np.unique(np.quantile(a, BIN_QUANTILES)))
    edges[0] = 0.0
    counts = np.histogram(a, bins=np.asarray(edges))[0]
    while len(edges) > 2 and counts[-1] < min_per_bin:  # merge a thin top bin downward
        del edges[-2]
        counts = np.histogram(a, bins=np.asarray(edges))[0]
    edges = np.asarray(edges)
    k = np.clip(np.searchsorted(edges, a, side="right") - 1, 0, edges.size - 2)
    q025, q975, kept = [], [], []
    at = residuals[peaks]
    wide = at.size >= min_peaks
    if wide:
        peak_lo, peak_hi = np.quantile(at, [0.025, 0.975])
        from_level = float(np.quantile(a[peaks], 0.25))
    for b in range(edges.size - 1):
        r = np.sort(residuals[k == b])
        lo, hi = (np.quantile(r, [0.025, 0.975]) if r.size else (0.0, 0.0))
        if wide and edges[b + 1] > from_level:
            lo, hi = min(lo, peak_lo), max(hi, peak_hi)
        q025.append(float(lo))
        q975.append(float(hi))
        kept.append(r[np.linspace(0, r.size - 1, min(keep, r.size)).astype(int)] if r.size else r)
    edges[-1] = np.inf  # a D̂ above every calibration sample takes the top bin's spread
    return Band(edges, np.asarray(q025), np.asarray(q975), kept)


def coefficient_sd(regressors: dict[str, np.ndarray], se: dict[str, float]) -> np.ndarray:
    """D̂'s standard deviation from the pooled coefficients' standard errors (covariances ignored).

    ``regressors`` by coefficient name (``j`` is the intercept and needs none).
    """
    var = se.get("j", 0.0) ** 2
    for name, x in regressors.items():
        var = var + (np.asarray(x, dtype=float) * se.get(name, 0.0)) ** 2
    return np.sqrt(var)


#: Largest peaks of |D| per calibration run whose residuals widen the band.
PEAK_MASK_N = 10


def peak_mask(D: np.ndarray, *, sfreq_hz: float, valid: np.ndarray, n: int = PEAK_MASK_N) -> np.ndarray:
    """The samples at a run's ``n`` largest peaks of |D| (at least 3 s apart), as a mask."""
    from fieldtest.core.peaks import largest_peaks

    mask = np.zeros(D.size, dtype=bool)
    mask[largest_peaks(D, sfreq_hz=sfreq_hz, n=n, valid=valid)] = True
    return mask


def coverage_at_peaks(D: np.ndarray, lo: np.ndarray, hi: np.ndarray, peaks: np.ndarray) -> float | None:
    """Share of the peak samples where D lies inside [lo, hi]."""
    if peaks.size == 0:
        return None
    return float(np.mean((D[peaks] >= lo[peaks]) & (D[peaks] <= hi[peaks])))
