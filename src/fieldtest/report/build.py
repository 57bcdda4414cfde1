"""Build the HTML and PDF reports from a run's stored stage outputs. Nothing is recomputed
except what only a figure needs (D on the raw wheelset clock for the alignment plot).

Templates live in ``templates/`` and are rendered with autoescaping on, so every string that
came from an input file (description, run id, channel names) is escaped.
"""

from __future__ import annotations

import datetime as dt
import json
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from fieldtest import __version__
from fieldtest.core import indices
from fieldtest.core.dsp import lowpass_valid
from fieldtest.core.signals import TIME_COLUMN
from fieldtest.io.store import read_table, table_columns, write_bytes
from fieldtest.report import figures

TEMPLATES = Path(__file__).parent / "templates"
MODEL_ORDER = ("D3", "D2", "D1")


@lru_cache(maxsize=1)
def _env():
    import jinja2

    env = jinja2.Environment(loader=jinja2.FileSystemLoader(TEMPLATES), autoescape=jinja2.select_autoescape(
        enabled_extensions=("html", "j2"), default_for_string=True), undefined=jinja2.StrictUndefined,
        trim_blocks=True, lstrip_blocks=True)
    env.filters["num"] = _num
    return env


def _num(value: Any, digits: int = 4) -> str:
    """A number for a table: significant digits, and an en dash for nothing."""
    if value is None or (isinstance(value, float) and not np.isfinite(value)):
        return "–"
    if isinstance(value, bool | str):
        return str(value)
    if isinstance(value, int):
        return str(value)
    return f"{value:.{digits}g}"


def _read_json(path: Path) -> dict | None:
    return json.loads(path.read_text(encoding="utf-8")) if path.is_file() else None


def _summary(root: Path, stage: str) -> dict:
    return _read_json(root / stage / "summary.json") or {}


def _optional_table(path: Path, columns: list[str] | None = None):
    """The artefact's ``columns`` that it has (all when None), or ``(None, {})`` without the file."""
    if not path.is_file():
        return None, {}
    if columns is not None:
        present = set(table_columns(path))
        columns = [c for c in columns if c in present]
    return read_table(path, columns)


def run_context(root: Path) -> dict:
    """Everything the run template shows, with its figures as inline SVG."""
    results = {"status": "failed", "errors": [], "warnings": [], "notes": [], "sync": None, "spectra": {}, "fits": {},
               "analytic": None, "peaks": [], "safety": None, "provenance": {},
               **(_read_json(root / "results.json") or {})}
    ingest, sync_s = _summary(root, "ingest"), _summary(root, "sync")
    run_meta = {"run_id": results.get("run_id", root.name), "description": "", "vehicle": None,
                "train_speed_kmh": None, "leeward_side": "right", "sources": {},
                **ingest.get("results", {}).get("run", {})}
    limits = (results.get("safety") or {}).get("limits", {"D": 0.8, "derailment": 0.8, "unloading": 0.65})
    figs: dict[str, str | None] = dict.fromkeys(
        ("alignment", "time_histories", "spectra", "fit_overlay", "scatter", "cerr"))

    aligned, a_meta = _optional_table(root / "sync" / "aligned.parquet", [TIME_COLUMN, "valid", "D", "roll_deg"])
    wheel, _ = _optional_table(root / "ingest" / "wheelset.parquet", [TIME_COLUMN, "P_left_N", "P_right_N"])
    post, _ = _optional_table(root / "ingest" / "posture.parquet", [TIME_COLUMN, "roll_deg"])
    lee = run_meta.get("leeward_side", "right")
    if aligned is not None and wheel is not None and post is not None:
        fs = a_meta["grid_rate_hz"]
        w = indices.leeward_frame(wheel, lee)
        D_raw, ok_raw = indices.overturning(w["P_lee_N"], w["P_wind_N"])
        roll_raw = indices.leeward_frame({"roll_deg": post["roll_deg"]}, lee)["roll_deg"]
        valid = aligned["valid"].astype(bool)
        smooth = lambda x, ok: lowpass_valid(x, ok & np.isfinite(x), sfreq_hz=fs, cutoff_hz=2.0, edge_s=0.5)[0]  # noqa: E731
        D_al = smooth(aligned["D"], valid)
        center = float(aligned[TIME_COLUMN][int(np.nanargmax(np.abs(D_al)))]) if np.isfinite(D_al).any() else 0.0
        figs["alignment"] = figures.alignment(
            {"t_D": wheel[TIME_COLUMN], "D": smooth(D_raw, ok_raw),
             "t_roll": post[TIME_COLUMN], "roll": smooth(roll_raw, np.ones(roll_raw.size, dtype=bool))},
            {"t_D": aligned[TIME_COLUMN], "D": D_al, "t_roll": aligned[TIME_COLUMN],
             "roll": smooth(aligned["roll_deg"], valid)}, center_s=center)

    filt, _ = _optional_table(root / "filter" / "filtered.parquet",
                             [TIME_COLUMN, "valid", "roll_deg", "lateral_m", "D", "QP_lee", "QP_wind"])
    if filt is not None:
        ok = filt["valid"].astype(bool)
        series = {"roll": np.where(ok, filt["roll_deg"], np.nan), "lateral": np.where(ok, filt["lateral_m"], np.nan),
                  "D": np.where(ok, filt["D"], np.nan)}
        if "QP_lee" in filt:
            series["QP"] = np.where(ok, np.fmax(np.abs(filt["QP_lee"]), np.abs(filt.get("QP_wind", filt["QP_lee"]))),
                                    np.nan)
        figs["time_histories"] = figures.time_histories(filt[TIME_COLUMN], series, limit_D=limits["D"],
                                                        limit_QP=limits["derailment"])

    amp, amp_meta = _optional_table(root / "spectrum" / "amplitude.parquet")
    if amp is not None:
        freq = amp.pop("freq_hz")
        dominant = {k: (v or {}).get("dominant_hz") for k, v in (results.get("spectra") or {}).items()}
        figs["spectra"] = figures.spectra(freq, amp, dominant, amp_meta.get("units", {}))

    pred, _ = _optional_table(root / "fit" / "predicted.parquet", [TIME_COLUMN, "valid", "D", *MODEL_ORDER])
    if pred is not None:
        ok = pred["valid"].astype(bool)
        D = np.where(ok, pred["D"], np.nan)
        models = {k: np.where(ok, pred[k], np.nan) for k in MODEL_ORDER if k in pred}
        figs["fit_overlay"] = figures.fit_overlay(pred[TIME_COLUMN], D, models)
        if "D3" in models:
            figs["scatter"] = figures.scatter_and_residuals(pred[TIME_COLUMN], D, models["D3"])
    peaks = results.get("peaks") or []
    fitted = [m for m in MODEL_ORDER if m in (results.get("fits") or {})]
    if peaks and fitted:
        figs["cerr"] = figures.cerr_bars(peaks, fitted)

    stages = []
    for stage in ("ingest", "sync", "filter", "spectrum", "fit"):
        s = _summary(root, stage)
        if s:
            stages.append({"name": stage, "version": s.get("version"), "params": s.get("params", {})})
    return {
        "results": results,
        "run": run_meta,
        "quality": {"sources": ingest.get("results", {}).get("quality", {}),
                    "sync": sync_s.get("results", {}).get("quality", {})},
        "limits": limits,
        "models": fitted,
        "figures": figs,
        "stages": stages,
        "grid_rate_hz": a_meta.get("grid_rate_hz"),
        "generated": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "fieldtest_version": __version__,
    }


def render_run(root: Path) -> str:
    """The run report's HTML."""
    return _env().get_template("run.html.j2").render(**run_context(root))


def render_campaign(out: Path) -> str:
    """The campaign report's HTML."""
    doc = _read_json(out / "campaign.json") or {"runs": [], "pooled": {}, "runs_agree": {}, "excluded_from_pooling": {}}
    coef = _read_json(out / "coefficients.json")
    fig = figures.campaign_coefficients(doc["runs"], (doc.get("pooled") or {}).get("D3")) if doc["runs"] else None
    links = {r["run_id"]: (out / r["run_id"] / "report.html").is_file() for r in doc["runs"]}
    return _env().get_template("campaign.html.j2").render(
        campaign=doc, coefficients=coef, figure=fig, links=links, title=out.name,
        generated=dt.datetime.now(dt.UTC).isoformat(timespec="seconds"), fieldtest_version=__version__)


def write_pdf(html: str, path: Path, *, base: Path) -> None:
    """Render HTML to PDF with WeasyPrint (print CSS, page numbers, vector SVG figures).

    Raises
    ------
    RuntimeError
        When WeasyPrint cannot load its system libraries (Pango), with what to install.
    """
    try:
        from weasyprint import HTML
    except OSError as exc:  # pragma: no cover - depends on the machine
        raise RuntimeError(
            "the PDF needs WeasyPrint's system libraries (Pango ≥ 1.44); on Debian or Ubuntu run "
            f"'apt-get install libpango-1.0-0 libpangoft2-1.0-0', then try again ({exc})") from exc
    write_bytes(path, HTML(string=html, base_url=str(base)).write_pdf())


def _write_report(html: str, folder: Path, stem: str, *, pdf: bool) -> list[Path]:
    write_bytes(folder / f"{stem}.html", html.encode("utf-8"))
    written = [folder / f"{stem}.html"]
    if pdf:
        write_pdf(html, folder / f"{stem}.pdf", base=folder)
        written.append(folder / f"{stem}.pdf")
    return written


def build_run_report(root: Path, *, pdf: bool = True) -> list[Path]:
    """Write ``report.html`` (and ``report.pdf``) into the run's output folder."""
    return _write_report(render_run(root), root, "report", pdf=pdf)


def build_campaign_report(out: Path, *, pdf: bool = True) -> list[Path]:
    """Write ``campaign.html`` (and ``campaign.pdf``) into the campaign's output folder."""
    return _write_report(render_campaign(out), out, "campaign", pdf=pdf)
