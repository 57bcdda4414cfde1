"""Map the posture clock onto the wheelset clock: ``t_w = offset + (1 + drift·1e-6)·t_p``.

Three methods, best first (docs/signal.md):

1. ``pulse``: a shared pulse recorded by both systems. Rising edges are located to a
   fraction of a sample, matched (the start stamps pick the right match among candidates),
   and offset and drift come from a least-squares line through the matched pairs.
2. ``xcorr``: cross-correlation of D against posture within a search window around the
   coarse offset from the start stamps; windows along the record give the drift. The lead
   of the wheel forces over the car-body posture is absorbed into the offset. It is in
   :mod:`fieldtest.core.xcorr`, with the physical lag of D that a pulse-synced run measures.
3. ``start``: the start stamps alone, good to a second or two when the clocks were set by
   hand, and to far less when both systems share GPS or PTP time (``sync.start_se_s``).

Ahead of all three, ``shared``: both logs come from one acquisition system (one file), so
there is one clock, and nothing to estimate.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fieldtest.errors import SyncError


@dataclass
class ClockMap:
    """How posture time maps to wheelset time, how it was found and how well."""

    method: str
    offset_s: float
    drift_ppm: float
    quality: float
    physical_lag_s: float | None = None
    #: Standard error of the mapped time at the middle of the measurements the map rests on
    #: (the matched pulse edges, or the correlation windows; for the start stamps, their
    #: stated accuracy): the shift the fit sees on average. None when too few correlation
    #: windows line up with D to measure it.
    offset_se_s: float | None = None
    #: Degrees of freedom of that standard error (what its t quantile needs: few windows, few)
    offset_se_dof: int | None = None
    details: dict = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    def to_wheelset(self, t_posture_s: np.ndarray) -> np.ndarray:
        """Posture-clock times on the wheelset clock."""
        return self.offset_s + (1.0 + self.drift_ppm * 1e-6) * np.asarray(t_posture_s, dtype=float)

    def to_dict(self) -> dict:
        out = {"method": self.method, "offset_s": self.offset_s, "offset_se_s": self.offset_se_s,
               "offset_se_dof": self.offset_se_dof, "drift_ppm": self.drift_ppm, "quality": self.quality}
        if self.physical_lag_s is not None:
            out["physical_lag_s"] = self.physical_lag_s
        return out


# --- pulse -----------------------------------------------------------------------------


def rising_edges(t: np.ndarray, v: np.ndarray, *, threshold: float | None = None, falling: bool = False,
                 median_step: float | None = None) -> np.ndarray:
    """Times of upward (or, with ``falling``, downward) crossings of ``threshold``.

    The threshold defaults to midway between the lowest and highest value; each crossing is
    linearly interpolated between the two samples around it. Crossings across a logging gap
    (a step longer than 1.5 median steps) are dropped: their time is not reliable. A record
    read in blocks passes the whole record's ``threshold`` and ``median_step``.
    """
    t = np.asarray(t, dtype=float)
    v = np.asarray(v, dtype=float)
    if falling:
        return rising_edges(t, -v, threshold=None if threshold is None else -threshold, median_step=median_step)
    finite = np.isfinite(v)
    if finite.sum() < 2:
        return np.empty(0)
    lo, hi = float(np.min(v[finite])), float(np.max(v[finite]))
    if threshold is None:
        if hi - lo <= 0:
            return np.empty(0)
        threshold = (lo + hi) / 2
    below = v < threshold
    k = np.flatnonzero(below[:-1] & ~below[1:] & finite[:-1] & finite[1:])
    if k.size == 0:
        return np.empty(0)
    dt_ = t[k + 1] - t[k]
    gap_ok = dt_ <= 1.5 * (np.median(np.diff(t)) if median_step is None else median_step)
    k, dt_ = k[gap_ok], dt_[gap_ok]
    frac = (threshold - v[k]) / (v[k + 1] - v[k])
    return t[k] + frac * dt_


def _nearest(sorted_ref: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    i = np.clip(np.searchsorted(sorted_ref, x), 1, sorted_ref.size - 1)
    left, right = sorted_ref[i - 1], sorted_ref[i]
    pick = np.where(np.abs(x - left) <= np.abs(right - x), i - 1, i)
    return pick, np.abs(sorted_ref[pick] - x)


def sync_by_pulse(edges_w: np.ndarray, edges_p: np.ndarray, *, coarse_offset_s: float, search_s: float,
                  sfreq_hz: float, max_drift_ppm: float = 200.0, min_edges: int = 3,
                  falling_w: np.ndarray | None = None, falling_p: np.ndarray | None = None) -> ClockMap:
    """Offset and drift from matched pulse edges.

    Parameters
    ----------
    edges_w, edges_p
        Rising-edge times on the wheelset and posture clocks.
    coarse_offset_s
        Offset the start stamps suggest; among equally good matches the closest wins.
    search_s
        Only offsets within this distance of ``coarse_offset_s`` are considered.
    sfreq_hz
        Sampling rate, which sets the matching tolerance.
    falling_w, falling_p
        Falling-edge times, when known: they join the line fit as further pairs, which halves
        the variance that sampling puts on offset and drift.

    Raises
    ------
    SyncError
        Too few edges, or no candidate offset matches at least ``min_edges`` edges.
    """
    ew, ep = np.sort(np.asarray(edges_w, float)), np.sort(np.asarray(edges_p, float))
    if ew.size < min_edges or ep.size < min_edges:
        raise SyncError(f"the sync pulse has too few edges (wheelset {ew.size}, posture {ep.size}; need {min_edges})")
    dt_ = 1.0 / sfreq_hz
    # Find the offset on the first two minutes of edges, where drift has not yet moved them far.
    early = ep[ep <= ep[0] + 120.0]
    tol = 2 * dt_ + max_drift_ppm * 1e-6 * 120.0
    cand = (ew[None, :] - early[:, None]).ravel()
    cand = np.unique(np.round(cand[np.abs(cand - coarse_offset_s) <= search_s] / dt_) * dt_)
    if cand.size == 0:
        raise SyncError(f"no pulse edges pair up within ±{search_s:g} s of the start-stamp offset {coarse_offset_s:.3f} s")
    scores = np.array([np.count_nonzero(_nearest(ew, early + c)[1] <= tol) for c in cand])
    best = int(scores.max())
    if best < min(min_edges, early.size):
        raise SyncError(f"no offset within ±{search_s:g} s matches {min_edges} pulse edges (best matches {best})")
    tops = cand[scores == best]
    chosen = float(tops[np.argmin(np.abs(tops - coarse_offset_s))])
    warnings = []
    rivals = tops[np.abs(tops - chosen) > 2 * tol]
    if rivals.size:
        warnings.append(f"sync pulse is ambiguous: offsets {chosen:.3f} s and {float(rivals[0]):.3f} s match equally "
                        f"well; {chosen:.3f} s, the nearer to the expected {coarse_offset_s:.3f} s, was taken")
    sets = [(ew, ep)]
    if falling_w is not None and falling_p is not None and len(falling_w) and len(falling_p):
        sets.append((np.sort(np.asarray(falling_w, float)), np.sort(np.asarray(falling_p, float))))
    a, b = chosen, 1.0
    for tolerance in (tol, 3 * dt_, 2 * dt_):
        xs, ys, n_rise = [], [], 0
        for i, (w, p) in enumerate(sets):
            j, dist = _nearest(w, a + b * p)
            m = dist <= tolerance
            xs.append(p[m])
            ys.append(w[j[m]])
            if i == 0:
                n_rise, matched = int(m.sum()), float(m.mean())
        x, y = np.concatenate(xs), np.concatenate(ys)
        if n_rise < 2:
            raise SyncError("pulse edges stopped matching while fitting the drift")
        b, a = np.polyfit(x, y, 1) if x.size >= 3 else (1.0, float(np.mean(y - x)))
    resid = y - (a + b * x)
    rms = float(np.sqrt(np.mean(resid**2)))
    # 1 when every edge matched and the residuals are no larger than sampling alone makes
    # them (uniform within a sample: rms dt/√12); falls to 0 at residuals of a sample or more.
    floor = dt_ / np.sqrt(12.0)
    quality = matched * float(np.clip(1.0 - max(0.0, rms - floor) / (dt_ - floor), 0.0, 1.0))
    return ClockMap("pulse", float(a), float((b - 1.0) * 1e6), quality, **line_se(resid, floor=floor),
                    details={"edges_wheelset": int(ew.size), "edges_posture": int(ep.size),
                             "edges_matched": n_rise, "pairs_fitted": int(x.size), "residual_rms_s": rms},
                    warnings=warnings)


#: A map whose offset is known this well (standard error, s) puts both logs on one true time:
#: the lead of D over the posture can be measured on it, and it absorbs none of that lead.
TRUE_TIME_SE_S = 1e-3


def on_true_time(method: str | None, offset_se_s: float | None) -> bool:
    """Whether a clock map puts both logs on one true time: one clock, a pulse, or start stamps within 1 ms."""
    if method in ("shared", "pulse"):
        return True
    return method == "start" and offset_se_s is not None and offset_se_s <= TRUE_TIME_SE_S


def line_se(resid: np.ndarray, *, fitted: int = 2, floor: float = 0.0) -> dict:
    """Standard error of a fitted line (or, with ``fitted=1``, a mean) at the mean of its points: ``s/√n``.

    ``s`` comes from the residuals with n − ``fitted`` degrees of freedom, and is at least
    ``floor`` (so two points that a line fits exactly still carry what sampling puts on each).
    Returns the :class:`ClockMap` fields ``offset_se_s`` and ``offset_se_dof``.
    """
    n = resid.size
    s = float(np.sqrt(np.sum(resid**2) / (n - fitted))) if n > fitted else 0.0
    return {"offset_se_s": max(s, floor) / float(np.sqrt(n)), "offset_se_dof": max(n - fitted, 1)}


def sync_by_start(coarse_offset_s: float | None, *, se_s: float = 1.0) -> ClockMap:
    """The start stamps alone: zero drift, and an offset good to ``se_s`` (a standard error, s).

    Clocks set by hand are good to a second or two; two systems that share GPS or PTP time
    are good to far less, and say so through ``se_s``.
    """
    if coarse_offset_s is None:
        raise SyncError("neither a sync pulse, nor a correlation, nor start stamps are available to align the clocks")
    # quality: 0.1 for stamps set by hand, towards 1 as a common time comes within TRUE_TIME_SE_S
    quality = float(np.clip(1.0 - se_s / TRUE_TIME_SE_S, 0.1, 1.0))
    return ClockMap("start", float(coarse_offset_s), 0.0, quality, offset_se_s=float(se_s),
                    warnings=[f"clocks aligned by the start stamps alone, taken as good to {se_s:g} s "
                              "(sync.start_se_s: set it to what a common GPS or PTP time gives, when both systems "
                              "use one)"])


def sync_shared(start_offset_s: float | None) -> ClockMap:
    """One acquisition system's clock for both logs: the offset its own start stamps give (0 without them),
    no drift, and no uncertainty."""
    return ClockMap("shared", float(start_offset_s or 0.0), 0.0, 1.0, offset_se_s=0.0)
