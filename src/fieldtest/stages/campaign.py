"""Campaign level: the per-run coefficient table, pooled coefficients, agreement, coefficients.json."""

from __future__ import annotations

import datetime as dt
import json
from pathlib import Path

import numpy as np

from fieldtest import __version__
from fieldtest.core.band import PEAK_MASK_N, calibrate, coefficient_sd
from fieldtest.core.blocks import carry_blocks
from fieldtest.core.models import MODELS
from fieldtest.core.peaks import PEAK_OVERLAP, PeakFinder
from fieldtest.core.pooling import pool
from fieldtest.core.sync import on_true_time
from fieldtest.io.blocks import TableReader
from fieldtest.io.store import write_json
from fieldtest.report.document import sync_method
from fieldtest.stages.filter import FILTERED
from fieldtest.stages.fit_checks import below_zero

CAMPAIGN_FILE = "campaign.json"
COEFFICIENTS_FILE = "coefficients.json"
COEFFICIENTS_SCHEMA = "fieldtest.coefficients/1"


def _row(results: dict) -> dict:
    fits = results.get("fits") or {}
    return {
        "run_id": results["run_id"],
        "status": results["status"],
        "error": results["errors"][0]["message"] if results["errors"] else None,
        "sync": results.get("sync"),
        "dominant_hz": {k: (v or {}).get("dominant_hz") for k, v in (results.get("spectra") or {}).items()},
        "fits": {name: {k: v for k, v in fit.items() if k in (*MODELS[name].names, "ci95", "se", "se_hac", "se_clock",
                                                              "r2", "rmse", "n", "n_eff", "n_eff_residual")}
                 for name, fit in fits.items()},
        "D_max": (results.get("safety") or {}).get("D_max"),
        "exceedances": len((results.get("safety") or {}).get("exceedances", [])),
    }


def aggregate(out: Path, run_ids: list[str]) -> dict:
    """Write ``OUT/campaign.json`` and, when any run was fitted, ``OUT/coefficients.json``.

    The pooled coefficients of each model are the random-effects combination of the runs
    that fitted it (:func:`fieldtest.core.pooling.pool`). When any run is on true time (one
    acquisition system's clock, a sync pulse, or start stamps on a common time good to 1 ms),
    only such runs are pooled: signal-based sync absorbs the lead of D over the posture and
    biases C and E (docs/model.md). A run whose D3 has C or E below zero (a posture channel's
    sign the other way round, which the fit warns of) is not pooled. Runs agree when Cochran's
    Q finds no
    difference in the slopes (C, E, H, I); j is not tested, since it carries each run's
    posture zero offsets. The prediction interval of
    coefficients.json is the 2.5–97.5 % range of the residuals that the pooled D3 leaves on
    every calibration run's valid samples.
    """
    results = {}
    for run_id in run_ids:
        path = out / run_id / "results.json"
        if path.is_file():
            results[run_id] = json.loads(path.read_text(encoding="utf-8"))
    rows = [_row(r) for r in results.values()]
    fitted = [r for r in results.values() if r["status"] == "ok" and r.get("fits")]
    # a run whose C or E is below zero, which no vehicle has, has a posture channel the other way round
    signs = {r["run_id"]: below_zero(r["fits"]["D3"]) for r in fitted if "D3" in r["fits"]}
    excluded = {run: f"D3's {' and '.join(k[0] for k in keys)} below zero, which no vehicle has: a posture channel's "
                     "sign looks the other way round (see the run's warning)" for run, keys in signs.items() if keys}
    fitted = [r for r in fitted if r["run_id"] not in excluded]
    sync = {r["run_id"]: r.get("sync") or {} for r in fitted}
    true_time = [r for r in fitted
                 if on_true_time(sync[r["run_id"]].get("method"), sync[r["run_id"]].get("offset_se_s"))]
    ok = true_time or fitted
    excluded |= {r["run_id"]: f"clocks aligned by {sync_method(sync[r['run_id']].get('method'))}; runs on true "
                              "time (one clock, a pulse, or start stamps good to 1 ms) are pooled"
                 for r in fitted if r not in ok}
    pooled = {}
    for name, spec in MODELS.items():
        runs = [r for r in ok if name in r["fits"]]
        if not runs:
            continue
        pooled[name] = {"runs": [r["run_id"] for r in runs]}
        for coef in spec.names:
            est = np.array([r["fits"][name][coef] for r in runs])
            # each run's own standard error: HAC's and its clock's (one run's clock error is
            # independent of another's, so it belongs with the run's variance)
            se = np.array([r["fits"][name]["se"][coef] for r in runs])
            pooled[name][coef] = pool(est, se)
    agree = {name: (None if len(p["runs"]) < 2 else
                    all(c["agree"] for k, c in p.items() if k not in ("runs", "j")))
             for name, p in pooled.items()}
    doc = {
        "schema": "fieldtest.campaign/1",
        "generated": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "fieldtest_version": __version__,
        "runs": rows,
        "pooled": pooled,
        "runs_agree": agree,
        "excluded_from_pooling": excluded,
        "sync_methods": sorted({(r.get("sync") or {}).get("method", "none") for r in ok}),
    }
    write_json(out / CAMPAIGN_FILE, doc)
    if "D3" in pooled:
        write_json(out / COEFFICIENTS_FILE, coefficients_doc(out, pooled["D3"], agree["D3"], ok))
    return doc


def coefficients_doc(out: Path, d3: dict, agree: bool, runs: list[dict]) -> dict:
    """coefficients.json: what `fieldtest predict` needs, and where it came from.

    The prediction band is calibrated on every calibration run's valid samples
    (:mod:`fieldtest.core.band`); its coverage at each run's largest peaks of |D| is
    reported, in sample, as the calibration's own check.
    """
    spec = MODELS["D3"]
    coef = {k: d3[k]["estimate"] for k in spec.names}
    se = {k: d3[k]["se"] for k in spec.names}
    samples = [_calibration_samples(out / r["run_id"] / "filter" / FILTERED, spec, coef, se,
                                    step=_fit_step(out / r["run_id"])) for r in runs]
    res = np.concatenate([s[1] for s in samples])
    band = calibrate(np.concatenate([s[0] for s in samples]), res, at_peaks=np.concatenate([s[2] for s in samples]))
    covered = []
    for *_, top in samples:
        lo, hi = band.limits(top["d_hat"], top["sd"])
        covered += [bool(a <= d <= b) for a, d, b in zip(lo, top["D"], hi, strict=True)]
    lags = [r["sync"]["physical_lag_s"] for r in runs if (r.get("sync") or {}).get("physical_lag_s") is not None]
    return {
        "schema": COEFFICIENTS_SCHEMA,
        "model": "D3",
        **coef,
        "ci95": {k: d3[k]["ci95"] for k in spec.names},
        "se": se,
        "prediction_interval": {"q025": float(np.quantile(res, 0.025)), "q975": float(np.quantile(res, 0.975))},
        "prediction_band": band.to_dict(),
        "coverage_at_peaks": {"share": float(np.mean(covered)) if covered else None, "peaks": len(covered)},
        "lag_s": float(-np.mean(lags)) if lags else None,
        "residual_sd": float(np.std(res)),
        "runs_agree": agree,
        "agreement": {k: {key: d3[k][key] for key in ("agree", "p_homogeneity", "i2", "tau2")} for k in spec.names},
        "filter": {"cutoff_hz": _cutoff(runs)},
        "calibration_runs": [r["run_id"] for r in runs],
        "provenance": {"fieldtest_version": __version__,
                       "generated": dt.datetime.now(dt.UTC).isoformat(timespec="seconds")},
    }


def _calibration_samples(path: Path, spec, coef: dict, se: dict, *, step: int, block: int = 2**19):
    """One run's samples for the prediction band, read block by block.

    D̂ and D − D̂ at the rows the fit used (valid, every ``step``-th: the low-passed series
    carries nothing between them), plus the rows of the run's ten largest peaks of |D|,
    marked; and D, D̂ and D̂'s own standard deviation at its three largest peaks, for the
    band's coverage there.
    """
    reader = TableReader(path)
    fs = reader.meta["grid_rate_hz"]
    columns = ["valid", "D", *spec.regressors]
    keep = 200 * PEAK_MASK_N
    while True:
        d_hats, residuals = [], []
        finders = {n: PeakFinder(sfreq_hz=fs, n=n, keep=keep) for n in (PEAK_MASK_N, 3)}
        for lo, a, b, hi in carry_blocks(reader.n_rows, block, PEAK_OVERLAP):
            cols = reader.read(columns, lo, hi)
            ok = cols["valid"].astype(bool) & np.isfinite(cols["D"])
            for finder in finders.values():
                finder.add(cols["D"], start=lo, valid=ok, own=(a, b))
            own = slice(a - lo, b - lo)
            take = ok[own] & (np.arange(a, b) % step == 0)
            d_hat = spec.predict({k: v[own] for k, v in cols.items()}, coef)
            d_hats.append(d_hat[take])
            residuals.append(cols["D"][own][take] - d_hat[take])
        rows = {n: finder.indices() for n, finder in finders.items()}
        if all(r is not None for r in rows.values()):
            break
        keep *= 8  # so many maxima near the largest that the separation rule needs more of them
    at = {}
    for n, found in rows.items():
        picked = [reader.read(columns, int(i), int(i) + 1) for i in found]
        cols = {k: np.concatenate([p[k] for p in picked] or [np.empty(0)]) for k in columns}
        d_hat = spec.predict(cols, coef)
        sd = coefficient_sd({c: cols[x] for c, x in zip(spec.coefficients, spec.regressors, strict=True)}, se)
        at[n] = {"D": cols["D"], "d_hat": d_hat, "sd": sd}
    peaks = at[PEAK_MASK_N]
    d_hat = np.concatenate([*d_hats, peaks["d_hat"]])
    residual = np.concatenate([*residuals, peaks["D"] - peaks["d_hat"]])
    marks = np.zeros(d_hat.size, dtype=bool)
    marks[d_hat.size - peaks["d_hat"].size:] = True
    return d_hat, residual, marks, at[3]


def _fit_step(run: Path) -> int:
    """The decimation the run's fit used (its fit stage's summary says it)."""
    summary = json.loads((run / "fit" / "summary.json").read_text(encoding="utf-8"))
    return int(summary["results"]["quality"]["fit_decimation"])


def _cutoff(runs: list[dict]) -> float:
    values = {r["provenance"]["params"].get("filter", {}).get("cutoff_hz") for r in runs}
    values.discard(None)
    return float(values.pop()) if len(values) == 1 else 2.0
