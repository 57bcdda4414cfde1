"""The run report's figures, from the stored tables read block by block.

Whole-run time histories are min/max envelopes built while the blocks pass; the views of
a few seconds (the alignment, the largest |D|, each reported peak) read only their rows.
Nothing is recomputed but what only a figure needs: D and roll low-passed around the
alignment window.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fieldtest.core import indices
from fieldtest.core.dsp import lowpass_valid
from fieldtest.core.envelope import Envelope
from fieldtest.core.signals import TIME_COLUMN
from fieldtest.io.blocks import TableReader
from fieldtest.io.tables import read_table
from fieldtest.report import figures
from fieldtest.report.document import Image

MODEL_ORDER = ("D3", "D2", "D1")
#: Seconds read beyond a low-passed window on each side: the 2 Hz filter has settled long before.
_PAD_S = 20.0
ALIGN_HALF_S, ZOOM_HALF_S = 8.0, 5.0
SCATTER_POINTS = 3000


def _reader(path: Path) -> TableReader | None:
    return TableReader(path) if path.is_file() else None


def _window(reader: TableReader, columns: list[str], t0: float, t1: float) -> dict[str, np.ndarray]:
    i, j = reader.rows_between(t0, t1)
    return reader.read([c for c in columns if c in reader.columns], i, j)


def _alignment(root: Path, lee: str, center: float) -> Image | None:
    aligned = _reader(root / "sync" / "aligned.parquet")
    wheel = _reader(root / "ingest" / "wheelset.parquet")
    post = _reader(root / "ingest" / "posture.parquet")
    if aligned is None or wheel is None or post is None:
        return None
    fs = aligned.meta["grid_rate_hz"]
    t0, t1 = center - ALIGN_HALF_S - _PAD_S, center + ALIGN_HALF_S + _PAD_S
    a = _window(aligned, [TIME_COLUMN, "valid", "D", "roll_deg"], t0, t1)
    w = _window(wheel, [TIME_COLUMN, "P_left_N", "P_right_N"], t0, t1)
    p = _window(post, [TIME_COLUMN, "roll_deg"], t0, t1)
    if min(a[TIME_COLUMN].size, w[TIME_COLUMN].size, p[TIME_COLUMN].size) < 64:
        return None

    def smooth(x, ok):
        return lowpass_valid(x, ok & np.isfinite(x), sfreq_hz=fs, cutoff_hz=2.0, edge_s=0.5)[0]

    lee_w = indices.leeward_frame(w, lee)
    D_raw, ok_raw = indices.overturning(lee_w["P_lee_N"], lee_w["P_wind_N"])
    roll_raw = indices.leeward_frame({"roll_deg": p["roll_deg"]}, lee)["roll_deg"]
    valid = a["valid"].astype(bool)
    return figures.alignment(
        {"t_D": w[TIME_COLUMN], "D": smooth(D_raw, ok_raw),
         "t_roll": p[TIME_COLUMN], "roll": smooth(roll_raw, np.ones(roll_raw.size, dtype=bool))},
        {"t_D": a[TIME_COLUMN], "D": smooth(a["D"], valid), "t_roll": a[TIME_COLUMN],
         "roll": smooth(a["roll_deg"], valid)}, center_s=center, half_width_s=ALIGN_HALF_S)


def _time_histories(filt: TableReader, limits: dict, block: int) -> Image:
    names = {"roll": "roll_deg", "lateral": "lateral_m", "D": "D"}
    has_qp = "QP_lee" in filt.columns
    keys = [*names, *(["QP"] if has_qp else [])]
    env = {k: Envelope(filt.n_rows, n_bins=figures.ENVELOPE_BINS) for k in keys}
    cols = [TIME_COLUMN, "valid", *names.values(), *(c for c in ("QP_lee", "QP_wind") if c in filt.columns)]
    for a in range(0, filt.n_rows, block):
        c = filt.read(cols, a, a + block)
        ok = c["valid"].astype(bool)
        for k, col in names.items():
            env[k].add(c[TIME_COLUMN], np.where(ok, c[col], np.nan), start=a)
        if has_qp:
            qp = np.fmax(np.abs(c["QP_lee"]), np.abs(c.get("QP_wind", c["QP_lee"])))
            env["QP"].add(c[TIME_COLUMN], np.where(ok, qp, np.nan), start=a)
    return figures.time_histories({k: e.result() for k, e in env.items()}, limit_D=limits["D"],
                                  limit_QP=limits["derailment"])


def _zoom(pred: TableReader, models: list[str], center: float, half: float) -> dict[str, tuple]:
    c = _window(pred, [TIME_COLUMN, "valid", "D", *models], center - half, center + half)
    ok = c["valid"].astype(bool)
    return {k: (c[TIME_COLUMN], np.where(ok, c[k], np.nan)) for k in ("D", *models) if k in c}


def _fit_figures(pred: TableReader, peaks: list[dict], block: int) -> dict[str, Image | None]:
    models = [m for m in MODEL_ORDER if m in pred.columns]
    keys = ["D", *models]
    env = {k: Envelope(pred.n_rows, n_bins=figures.ENVELOPE_BINS) for k in keys}
    residual = Envelope(pred.n_rows, n_bins=figures.ENVELOPE_BINS)
    cols = [TIME_COLUMN, "valid", *keys]
    n_pairs, top, top_t = 0, -np.inf, None
    for a in range(0, pred.n_rows, block):
        c = pred.read(cols, a, a + block)
        ok = c["valid"].astype(bool)
        D = np.where(ok, c["D"], np.nan)
        for k in keys:
            env[k].add(c[TIME_COLUMN], np.where(ok, c[k], np.nan), start=a)
        mag = np.abs(D)
        if np.isfinite(mag).any() and np.nanmax(mag) > top:  # the first largest |D|, as nanargmax
            i = int(np.nanargmax(mag))
            top, top_t = float(mag[i]), float(c[TIME_COLUMN][i])
        if "D3" in c:
            pair = np.isfinite(D) & np.isfinite(c["D3"])
            n_pairs += int(pair.sum())
            residual.add(c[TIME_COLUMN], np.where(pair, D - c["D3"], np.nan), start=a)
    out: dict[str, Image | None] = {"fit_overlay": None, "scatter": None, "peak_zooms": None}
    center = top_t if top_t is not None else float(pred.read([TIME_COLUMN], 0, 1)[TIME_COLUMN][0])
    out["fit_overlay"] = figures.fit_overlay({k: e.result() for k, e in env.items()},
                                             _zoom(pred, models, center, ZOOM_HALF_S))
    if "D3" in models and n_pairs:
        step, seen, xs, ys = max(1, n_pairs // SCATTER_POINTS), 0, [], []
        for a in range(0, pred.n_rows, block):  # every step-th pair of the record, as one index would pick
            c = pred.read([TIME_COLUMN, "valid", "D", "D3"], a, a + block)
            D = np.where(c["valid"].astype(bool), c["D"], np.nan)
            idx = np.flatnonzero(np.isfinite(D) & np.isfinite(c["D3"]))
            pick = idx[(seen + np.arange(idx.size)) % step == 0]
            seen += idx.size
            xs.append(c["D3"][pick])
            ys.append(D[pick])
        out["scatter"] = figures.scatter_and_residuals(np.concatenate(ys), np.concatenate(xs), residual.result())
    if peaks:
        out["peak_zooms"] = figures.peak_zooms([_zoom(pred, models, p["time_s"], ZOOM_HALF_S) for p in peaks],
                                               [p["time_s"] for p in peaks])
    return out


def run_figures(root: Path, results: dict, lee: str, limits: dict, fitted: list[str], *, block: int = 2**19
                ) -> dict[str, Image | None]:
    """Every figure of the run report that its stored outputs allow (None for the others)."""
    figs: dict[str, Image | None] = dict.fromkeys(
        ("alignment", "time_histories", "spectra", "fit_overlay", "peak_zooms", "scatter", "cerr"))
    peaks = results.get("peaks") or []
    if peaks:  # the peaks are the low-passed |D|'s largest maxima: the alignment is shown at the largest
        figs["alignment"] = _alignment(root, lee, max(peaks, key=lambda p: abs(p["D"]))["time_s"])
    filt = _reader(root / "filter" / "filtered.parquet")
    if filt is not None and filt.n_rows:
        figs["time_histories"] = _time_histories(filt, limits, block)
    amp_path = root / "spectrum" / "amplitude.parquet"
    if amp_path.is_file():
        amp, amp_meta = read_table(amp_path)
        freq = amp.pop("freq_hz")
        dominant = {k: (v or {}).get("dominant_hz") for k, v in (results.get("spectra") or {}).items()}
        figs["spectra"] = figures.spectra(freq, amp, dominant, amp_meta.get("units", {}))
    pred = _reader(root / "fit" / "predicted.parquet")
    if pred is not None and pred.n_rows:
        figs.update(_fit_figures(pred, peaks, block))
    if peaks and fitted:
        figs["cerr"] = figures.cerr_bars(peaks, fitted)
    return figs
