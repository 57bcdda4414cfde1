"""Coverage of fieldtest's intervals on simulated runs with known truth: `make bench-coverage`.

Each figure is a share of trials whose truth the stated interval holds, with its 95 %
binomial (Wilson) interval, so a reader can tell a real shortfall from chance.

1. **C and E intervals** of D3 (fieldtest.core.regression.fit_model, as the fit stage calls
   it): 180 s runs at 260 Hz of wind-driven roll and lateral motion (a 0.5 Hz and a 1.0 Hz
   mode), D = C·θ + E·y + j + a residual that is either AR(1) (ρ = 0.995 per 260 Hz sample) or
   narrow-band (a 1.3 Hz resonance), low-passed at 2 Hz and decimated to 26 Hz as the fit
   stage does.
2. **Pooled intervals** (fieldtest.core.pooling.pool) of campaigns of five such runs whose
   true C and E differ from run to run (between-run sd 8 % of C and E); three times as many
   campaigns as trials, since its target lies closest to the nominal 95 %.
3. **The prediction band at the peaks** (fieldtest.core.band): a five-run calibration, in
   which D leads the posture by 0.15 s, calibrates the band; on held-out posture-only runs of
   the same population, the share of the three largest peaks of the true D that lie inside it.
4. **Dominant frequency** (fieldtest.core.spectral_peak): 180 s records of a 0.48 Hz mode with
   10 % damping under white and under wind-coloured forcing; the share within 0.03 Hz of the
   mode's spectral peak, and the share the stated uncertainty covers.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from scipy import signal

sys.path.insert(0, str(Path(__file__).parent))

FS, FIT_FS, DURATION_S = 260.0, 26.0, 180.0
C_TRUE, E_TRUE, J_TRUE = 0.13, 1.8, 0.01


def wilson(hits: int, n: int) -> tuple[float, float]:
    """The 95 % Wilson interval of a binomial share."""
    z = 1.959963984540054
    p = hits / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return centre - half, centre + half


def mode(rng, n: int, f0: float, zeta: float) -> np.ndarray:
    w0 = 2 * np.pi * f0
    b, a = signal.bilinear([w0**2], [1, 2 * zeta * w0, w0**2], FS)
    x = signal.lfilter(b, a, rng.standard_normal(n + 20_000))[20_000:]
    return x / x.std()


def posture(rng, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Roll (deg) and lateral (m) that move together, as under a crosswind."""
    a, b = mode(rng, n, 0.5, 0.15), mode(rng, n, 1.0, 0.15)
    return 1.2 * a + 0.3 * b, 0.02 * (0.7 * a + 0.7 * b)


def residual(rng, n: int, kind: str) -> np.ndarray:
    if kind == "ar1":
        e = signal.lfilter([1.0], [1.0, -0.995], rng.standard_normal(n + 5000))[5000:]
    else:
        e = mode(rng, n, 1.3, 0.05)
    return 0.02 * e / e.std()


def fit_run(rng, kind: str, C: float = C_TRUE, E: float = E_TRUE, lead_s: float = 0.0):
    from fieldtest.core.dsp import lowpass
    from fieldtest.core.models import MODELS
    from fieldtest.core.regression import fit_model

    n = int(DURATION_S * FS)
    shift = int(round(lead_s * FS))
    roll, lat = posture(rng, n + shift)
    # D leads the posture by lead_s: D(t) follows the posture at t + lead_s
    D = C * roll[shift:] + E * lat[shift:] + J_TRUE + residual(rng, n, kind)
    roll, lat = roll[:n], lat[:n]
    f = {k: lowpass(v, sfreq_hz=FS, cutoff_hz=2.0) for k, v in (("roll_deg", roll), ("lateral_m", lat), ("D", D))}
    step = int(FS / FIT_FS)
    fit = fit_model(MODELS["D3"], {k: f[k][::step] for k in ("roll_deg", "lateral_m")}, f["D"][::step])
    return fit, f


def coefficient_coverage(rng, trials: int) -> list[tuple[str, int, int]]:
    rows = []
    for kind in ("ar1", "narrow-band"):
        hits = {"C_per_deg": 0, "E_per_m": 0}
        for _ in range(trials):
            fit, _ = fit_run(rng, kind)
            for key, true in (("C_per_deg", C_TRUE), ("E_per_m", E_TRUE)):
                lo, hi = fit.ci95[key]
                hits[key] += lo <= true <= hi
        rows += [(f"{key[0]} interval, {kind} residuals", hits[key], trials) for key in hits]
    return rows


def pooled_coverage(rng, campaigns: int, runs: int = 5) -> list[tuple[str, int, int]]:
    from fieldtest.core.pooling import pool

    hits = {"C_per_deg": 0, "E_per_m": 0}
    for _ in range(campaigns):
        fits = [fit_run(rng, "ar1", C=C_TRUE * (1 + 0.08 * rng.standard_normal()),
                        E=E_TRUE * (1 + 0.08 * rng.standard_normal()))[0] for _ in range(runs)]
        for key, true in (("C_per_deg", C_TRUE), ("E_per_m", E_TRUE)):
            res = pool(np.array([f.coefficients[key] for f in fits]), np.array([f.se[key] for f in fits]))
            hits[key] += res["ci95"][0] <= true <= res["ci95"][1]
    return [(f"pooled {key[0]}, {runs} runs that differ (sd 8 %)", hits[key], campaigns) for key in hits]


def band_coverage(rng, campaigns: int, held_out: int = 4) -> list[tuple[str, int, int]]:
    from fieldtest.core.band import calibrate, coefficient_sd, peak_mask
    from fieldtest.core.models import MODELS
    from fieldtest.core.peaks import largest_peaks
    from fieldtest.core.pooling import pool

    spec = MODELS["D3"]
    hits = total = const_hits = 0
    for _ in range(campaigns):
        draw = lambda: (C_TRUE * (1 + 0.05 * rng.standard_normal()), E_TRUE * (1 + 0.05 * rng.standard_normal()))  # noqa: E731
        calib = [fit_run(rng, "ar1", *draw(), lead_s=0.15) for _ in range(5)]
        coef = {k: pool(np.array([f.coefficients[k] for f, _ in calib]),
                        np.array([f.se[k] for f, _ in calib])) for k in spec.names}
        beta, se = {k: v["estimate"] for k, v in coef.items()}, {k: v["se"] for k, v in coef.items()}
        d_hat = [spec.predict(f, beta) for _, f in calib]
        resid = np.concatenate([f["D"] - d for (_, f), d in zip(calib, d_hat, strict=True)])
        marks = np.concatenate([peak_mask(f["D"], sfreq_hz=FS, valid=np.ones(f["D"].size, bool)) for _, f in calib])
        band = calibrate(np.concatenate(d_hat), resid, at_peaks=marks)
        q025, q975 = np.quantile(resid, [0.025, 0.975])
        for _ in range(held_out):
            _, f = fit_run(rng, "ar1", *draw(), lead_s=0.15)
            dh = spec.predict(f, beta)
            lo, hi = band.limits(dh, coefficient_sd({"C_per_deg": f["roll_deg"], "E_per_m": f["lateral_m"]}, se))
            for i in largest_peaks(f["D"], sfreq_hz=FS, n=3):
                total += 1
                hits += lo[i] <= f["D"][i] <= hi[i]
                const_hits += dh[i] + q025 <= f["D"][i] <= dh[i] + q975
    return [("prediction band at the 3 largest peaks (level-dependent)", hits, total),
            ("  for comparison: a constant band from all residuals", const_hits, total)]


def frequency_coverage(rng, trials: int) -> list[tuple[str, int, int]]:
    from fieldtest.core.spectral_peak import spectral_peak

    n = int(DURATION_S * FS)
    f_peak = 0.48 * np.sqrt(1 - 2 * 0.1**2)
    rows = []
    for forcing in ("white", "wind-coloured"):
        within = covered = 0
        for _ in range(trials):
            x = mode(rng, n, 0.48, 0.1)
            if forcing != "white":
                b, a = signal.butter(1, 0.15, fs=FS)
                x = x + 30 * signal.lfilter(b, a, rng.standard_normal(n))
            peak = spectral_peak(x, sfreq_hz=FS)
            err = abs(peak.freq_hz - f_peak)
            within += err <= 0.03
            covered += err <= peak.uncertainty_hz
        rows += [(f"roll frequency within 0.03 Hz, {forcing} forcing", within, trials),
                 (f"  its stated uncertainty covers the error, {forcing}", covered, trials)]
    return rows


def clock_coverage(rng, trials: int) -> list[tuple[str, int, int]]:
    """C and E intervals when the clocks are aligned by cross-correlation, as the sync stage does.

    The lateral displacement follows roll through a 0.1 s first-order lag, a phase such as a
    car body's sway modes put between them (it is what makes E sensitive to the clock). The
    posture is logged on its own clock (an offset of 2–3 s and a drift within ±60 ppm),
    cross-correlation finds the map and its standard error, the posture is put on the wheelset
    clock by that map, and D3 is fitted with and without the clock's part of the intervals.
    """
    from fieldtest.core.dsp import lowpass
    from fieldtest.core.models import MODELS
    from fieldtest.core.regression import clock_sensitivity, fit_model
    from fieldtest.core.xcorr import sync_by_xcorr

    spec, n, step = MODELS["D3"], int(DURATION_S * FS), int(FS / FIT_FS)
    t_w = np.arange(n) / FS
    hits = {(key, part): 0 for key in ("C_per_deg", "E_per_m") for part in ("HAC", "clock")}
    lag_b, lag_a = signal.bilinear([1.0], [0.1, 1.0], FS)
    for _ in range(trials):
        roll, lat = posture(rng, n)
        lat = signal.lfilter(lag_b, lag_a, lat)
        D = C_TRUE * roll + E_TRUE * lat + J_TRUE + residual(rng, n, "ar1")
        offset, drift = 2.0 + rng.uniform(0, 1), rng.uniform(-60, 60)
        t_p = np.arange(int((DURATION_S - 4.0) * FS)) / FS
        at_w = offset + (1 + drift * 1e-6) * t_p
        logged = {"roll_deg": np.interp(at_w, t_w, roll), "lateral_m": np.interp(at_w, t_w, lat)}
        clock = sync_by_xcorr(t_w, D, t_p, logged, coarse_offset_s=offset + 0.7, search_s=5.0, sfreq_hz=FS,
                              window_s=30.0)
        back = (t_w - clock.offset_s) / (1 + clock.drift_ppm * 1e-6)  # each wheelset time on the posture clock
        ok = (back >= t_p[0]) & (back <= t_p[-1])
        f = {k: lowpass(np.interp(back[ok], t_p, v), sfreq_hz=FS, cutoff_hz=2.0) for k, v in logged.items()}
        f["D"] = lowpass(D[ok], sfreq_hz=FS, cutoff_hz=2.0)
        rates = {k: np.gradient(f[k], t_w[ok])[::step] for k in ("roll_deg", "lateral_m")}
        cols = {k: f[k][::step] for k in ("roll_deg", "lateral_m")}
        fit = fit_model(spec, cols, f["D"][::step])
        sens = clock_sensitivity(spec, lambda cols=cols, rates=rates, y=f["D"][::step]: iter(
            [({**cols, "d roll": rates["roll_deg"], "d lat": rates["lateral_m"]}, y)]),
            fit.coefficients, {"roll_deg": "d roll", "lateral_m": "d lat"})
        widened = fit.with_clock(sens, clock.offset_se_s, clock.offset_se_dof)
        for key, true in (("C_per_deg", C_TRUE), ("E_per_m", E_TRUE)):
            for part, used in (("HAC", fit), ("clock", widened)):
                lo, hi = used.ci95[key]
                hits[key, part] += lo <= true <= hi
    return [(f"{key[0]} interval, clocks by cross-correlation, {'HAC alone' if part == 'HAC' else 'with the clock'}",
             h, trials) for (key, part), h in hits.items()]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--trials", type=int, default=100, help="runs (campaigns) per figure")
    parser.add_argument("--seed", type=int, default=2026)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    # pooling's share is the one whose target sits closest to nominal: three times the campaigns
    rows = (coefficient_coverage(rng, args.trials) + pooled_coverage(rng, 3 * args.trials)
            + band_coverage(rng, max(1, args.trials // 4)) + frequency_coverage(rng, args.trials)
            + clock_coverage(rng, args.trials))
    print(f"coverage on simulated runs (seed {args.seed}); nominal 95 % unless said otherwise\n")
    print("| what | covered | trials | share | 95 % binomial interval |")
    print("|---|---:|---:|---:|---|")
    for what, hits, n in rows:
        lo, hi = wilson(hits, n)
        print(f"| {what} | {hits} | {n} | {hits / n:.1%} | {lo:.1%}–{hi:.1%} |")


if __name__ == "__main__":
    main()
