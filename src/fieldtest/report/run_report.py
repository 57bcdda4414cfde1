"""The run report as a :class:`~fieldtest.report.document.Document`, from a run's stored outputs.

Nothing is recomputed except what only a figure needs (D on the raw wheelset clock for the
alignment plot).
"""

from __future__ import annotations

import datetime as dt
import json
from pathlib import Path

from fieldtest import __version__
from fieldtest.report.document import (
    Cell,
    Document,
    Figure,
    Heading,
    Image,
    Items,
    Paragraph,
    Section,
    Table,
    cells,
    interval,
    num,
    numeric,
    short_time,
    sync_method,
)
from fieldtest.report.run_figures import MODEL_ORDER, run_figures

NOT_AVAILABLE = "Not available for this run."


def read_json(path: Path) -> dict | None:
    return json.loads(path.read_text(encoding="utf-8")) if path.is_file() else None


def now() -> str:
    return dt.datetime.now(dt.UTC).isoformat(timespec="seconds")


def _summary(root: Path, stage: str) -> dict:
    return read_json(root / stage / "summary.json") or {}


def _status(status: str) -> Cell:
    return Cell(status, "ok" if status == "ok" else "failed")


def figure_or_note(image: Image | None, caption: str) -> Figure | Paragraph:
    return Figure(image, caption) if image is not None else Paragraph(NOT_AVAILABLE, note=True)


def _summary_section(r: dict, run: dict) -> Section:
    sources = ", ".join(f"{name} ({fmt})" for name, fmt in (run.get("sources") or {}).items())
    rows = [cells(Cell("run", "head"), run["run_id"], Cell("status", "head"), _status(r["status"])),
            cells(Cell("vehicle", "head"), run.get("vehicle") or "–", Cell("sources", "head"), sources)]
    d3 = (r.get("fits") or {}).get("D3")
    if d3:
        rows.append([Cell("D3 fit", "head"), Cell(f"C = {num(d3['C_per_deg'])} /deg, E = {num(d3['E_per_m'])} /m, "
                                                  f"j = {num(d3['j'])}, R² = {num(d3['r2'])}", span=3)])
    if r.get("safety"):
        rows.append(cells(Cell("peak |D|", "head"), num(r["safety"]["D_max"]), Cell("exceedances", "head"),
                          str(len(r["safety"]["exceedances"]))))
    blocks: list = [Table(rows)]
    if r.get("errors"):
        blocks += [Heading("Errors"), Items([(e["stage"], e["message"]) for e in r["errors"]], warnings=True)]
    blocks.append(Heading("Warnings"))
    blocks.append(Items([("", w) for w in r["warnings"]], warnings=True) if r.get("warnings")
                  else Paragraph("None.", note=True))
    if r.get("notes"):
        blocks += [Heading("Notes"), Items([("", n) for n in r["notes"]])]
    return Section("summary", "Summary", blocks)


def _quality_section(r: dict, quality: dict, figs: dict) -> Section:
    rows = []
    for name, q in quality["sources"].items():
        tb = q["timebase"]
        rows.append(cells(name, q["file"], Cell(str(tb["n_samples"]), "num"), Cell(num(tb["rate_hz"], 6), "num"),
                          Cell(f"{round(tb['rate_deviation'] * 100, 3) + 0.0:+.3f} %", "num"),  # no "-0.000"
                          Cell(str(len(tb["gaps"])), "num"),
                          Cell(str(tb["missing_samples"]), "num")))
    blocks: list = [Table(rows, ["source", "file", "samples", "measured rate (Hz)", "deviation", "gaps",
                                 "missing samples"])]
    if r.get("sync"):
        s, qs = r["sync"], quality["sync"]
        spikes = sum((qs.get("spikes_removed") or {}).values())
        blocks.append(Table([cells(sync_method(s["method"]), *numeric(
            num(s["offset_s"], 7), short_time(s.get("offset_se_s")), num(s["drift_ppm"], 4), num(s["quality"], 3),
            num(s.get("physical_lag_s"), 3), str(spikes),
            f"{num(qs.get('invalid_samples'))} of {num(qs.get('grid_samples'))}"))],
            ["sync method", "offset (s)", "its standard error", "drift (ppm)", "quality", "physical lag of D (s)",
             "spikes removed", "invalid grid samples"]))
        blocks.append(Paragraph("t_wheelset = offset + (1 + drift·10⁻⁶)·t_posture. A negative physical lag means "
                                "D leads the posture.", note=True))
    one_clock = (r.get("sync") or {}).get("method") == "shared"
    blocks.append(figure_or_note(figs["alignment"], "D and roll, each low-passed at 2 Hz and normalised, around the "
                                 "largest |D|: " + ("both on the one clock of the system that logged them (the two "
                                                    "panels are the same)." if one_clock else
                                                    "on their own clocks, then after sync.")))
    return Section("quality", "Data quality", blocks)


def _spectra_section(r: dict, figs: dict) -> Section:
    blocks: list = []
    if r.get("spectra"):
        rows = []
        for name, s in r["spectra"].items():
            if s:
                rows.append(cells(name, *numeric(
                    num(s["dominant_hz"], 4), num(s.get("uncertainty_hz"), 2), num(s.get("half_power_width_hz"), 3),
                    num(s.get("damping_ratio"), 2), num(s["amplitude"], 3)), _peak_flag(s),
                    ", ".join(num(p["freq_hz"], 3) for p in s["next_peaks"])))
            else:
                rows.append([Cell(name), Cell("no peak in the band", span=7)])
        blocks.append(Table(rows, ["signal", "dominant (Hz)", "± 95 % (Hz)", "half-power width (Hz)", "damping ζ",
                                   "amplitude", "peak", "next peaks (Hz)"]))
        bins = {num(s["resolution_hz"], 3) for s in r["spectra"].values() if s and s.get("resolution_hz")}
        blocks.append(Paragraph(
            "Dominant frequency: the peak of a resonance fitted to the Welch spectrum (docs/signal.md), with the 95 % "
            "half-width of its jackknife interval; ζ is the fitted damping ratio (– where the highest bin was used). "
            f"Welch bin width {', '.join(sorted(bins))} Hz; the bin width is not the accuracy.", note=True))
    methods = {s.get("amplitude_spectrum") for s in (r.get("spectra") or {}).values() if s}
    what = next(iter(methods)) if len(methods) == 1 else "whole record"
    source = "" if what == "whole record" else f" A long record: each spectrum is the {what}."
    blocks.append(figure_or_note(figs["spectra"], "Single-sided amplitude spectra (Hann window, mean and trend "
                                 f"removed); dotted: the dominant frequency.{source}"))
    return Section("spectra", "Spectra", blocks)


def _peak_flag(s: dict) -> str:
    """How far a dominant frequency can be read as a mode's: at the band's edge, no clear peak, or clear."""
    if s.get("at_band_edge"):
        return "at the band's edge"
    return "clear" if s.get("clear_peak") else "no clear peak"


def _fit_section(r: dict, models: list[str], figs: dict) -> Section:
    blocks: list = []
    if r.get("fits"):
        coef_rows, model_rows = [], []
        for m in models:
            f = r["fits"][m]
            for k in f["ci95"]:
                coef_rows.append(cells(m, k, *numeric(
                    num(f[k], 5), interval(f["ci95"][k]), num(f["se_hac"][k], 3),
                    num((f.get("se_clock") or {}).get(k), 3), num(f["n_eff"][k], 4), interval(f["ci95_ols"][k]))))
            model_rows.append(cells(m, *numeric(
                num(f["r2"], 5), num(f["rmse"], 3), str(f["n"]), num(f["n_eff_residual"], 4), str(f["hac_maxlags"]))))
        blocks.append(Table(coef_rows, ["model", "coefficient", "estimate", "95 % interval", "s.e. (HAC)",
                                        "s.e. (clock)", "effective n", "95 % interval (OLS)"]))
        blocks.append(Paragraph("The 95 % interval combines the HAC standard error (the residual noise, with its "
                                "autocorrelation) and the clock's (how far the coefficient moves within the clock "
                                "offset's standard error) in quadrature, with a t quantile on the effective n. A "
                                "dash for the clock: its uncertainty was not measured, and the interval leaves it "
                                "out. The OLS interval assumes independent residuals, for comparison.", note=True))
        blocks.append(Table(model_rows, ["model", "R²", "RMSE", "n", "effective n of the residual", "HAC lag"]))
    else:
        blocks.append(Paragraph("No model was fitted.", note=True))
    blocks.append(figure_or_note(figs["fit_overlay"], "Measured D with D1, D2 and D3: the whole run, and 10 s around "
                                 "the largest |D|."))
    blocks.append(figure_or_note(figs["scatter"], "Left: measured D against D3. Right: the residual D − D3 against "
                                 "time."))
    return Section("fit", "Fit", blocks)


def _peaks_section(r: dict, models: list[str], figs: dict) -> Section:
    blocks: list = []
    if r.get("peaks"):
        header = ["peak", "time (s)", "D"] + [h for m in models for h in (m, f"CerrD {m}")]
        rows = [cells(f"P{i}", *numeric(
            num(p["time_s"], 6), num(p["D"], 4), *[x for m in models for x in (num(p.get(m), 4),
                                                                            num(p.get(f"cerr_{m}"), 3))]))
                for i, p in enumerate(r["peaks"], 1)]
        blocks.append(Table(rows, header))
        blocks.append(figure_or_note(figs["peak_zooms"], "Measured D and the models 10 s around each peak."))
    blocks.append(figure_or_note(figs["cerr"], "Error coefficient CerrD = (Dᵢ − D)/D at the peaks (Eq. 31)."))
    return Section("peaks", "Peaks", blocks)


def _analytic_section(r: dict, models: list[str]) -> Section:
    a = r.get("analytic")
    if not a:
        return Section("analytic", "Analytic and fitted coefficients",
                       [Paragraph("The vehicle could not be resolved: no analytic coefficients.", note=True)])
    d3 = (r.get("fits") or {}).get("D3")
    rows = []
    for k in ("C_per_deg", "E_per_m", "H_per_ms2", "I_per_ms2"):
        fitted = [Cell(num(r["fits"][m][k], 4) if k in r["fits"][m] else "–", "num") for m in models]
        rows.append(cells(k, Cell(num(a[k], 4), "num"), *fitted, *_against_d3(a[k], d3, k)))
    return Section("analytic", "Analytic and fitted coefficients", [
        Table(rows, ["coefficient", "analytic (vehicle file)", *[f"fitted {m}" for m in models],
                     "D3 against analytic", "analytic inside D3's 95 % interval"]),
        Paragraph("Analytic H and I follow the paper's Eq. (18) sign convention; fitted values come out with the "
                  f"opposite sign (docs/model.md). P_st = {num(a.get('P_st_N'), 5)} N. The interval is the fit's "
                  "(noise and clock); it does not hold the vehicle file's own uncertainty.", note=True)])


def _against_d3(analytic, d3: dict | None, key: str) -> list[Cell]:
    """D3's relative difference from an analytic C or E, and whether the analytic value is inside D3's interval."""
    if not d3 or key not in d3 or key not in ("C_per_deg", "E_per_m") or not analytic:
        return [Cell("–", "num"), Cell("–")]
    lo, hi = d3["ci95"][key]
    return [Cell(f"{d3[key] / analytic - 1.0:+.1%}", "num"), Cell("yes" if lo <= analytic <= hi else "no")]


def _safety_section(r: dict, limits: dict) -> Section:
    s = r.get("safety")
    if not s:
        return Section("safety", "Safety", [Paragraph(NOT_AVAILABLE, note=True)])
    head = lambda t: Cell(t, "head")  # noqa: E731
    blocks: list = [Table([
        [head("D_max"), Cell(num(s["D_max"], 4), "num"), head("limit"), Cell(num(limits["D"]), "num")],
        [head("derailment_max (Q/P)"), Cell(num(s["derailment_max"], 4), "num"), head("limit"),
         Cell(num(limits["derailment"]), "num")],
        [head("unloading_max"), Cell(num(s["unloading_max"], 4), "num"), head("limit"),
         Cell(num(limits["unloading"]), "num")]])]
    if s["exceedances"]:
        rows = [cells(str(e["index"]), *numeric(
            num(e["start_s"], 6), num(e["end_s"], 6), num(e["end_s"] - e["start_s"], 3), num(e["max"], 4),
            num(e["position_m"] / 1000, 7) if "position_m" in e else "–")) for e in s["exceedances"]]
        blocks.append(Table(rows, ["index", "start (s)", "end (s)", "duration (s)", "extreme", "position (km)"]))
    else:
        blocks.append(Paragraph("No exceedance of any limit.", note=True))
    return Section("safety", "Safety", blocks)


def _provenance_section(r: dict, stages: list[dict]) -> Section:
    prov = r.get("provenance") or {}
    libraries = [[Cell("fieldtest", "head"), Cell(prov.get("fieldtest_version", "–"))]]
    libraries += [[Cell(name, "head"), Cell(str(v))] for name, v in (prov.get("libraries") or {}).items()]
    return Section("provenance", "Provenance", [
        Table(libraries),
        Heading("Input files"),
        Table([cells(f, Cell(h, "pre")) for f, h in (prov.get("inputs") or {}).items()], ["file", "sha256"]),
        Heading("Stages"),
        Table([cells(s["name"], Cell(str(s["version"]), "num"), Cell(json.dumps(s["params"], indent=1), "pre"))
               for s in stages], ["stage", "version", "parameters"]),
    ])


def run_document(root: Path) -> Document:
    """The run report of the run whose outputs are in ``root``."""
    r = {"status": "failed", "errors": [], "warnings": [], "notes": [], "sync": None, "spectra": {}, "fits": {},
         "analytic": None, "peaks": [], "safety": None, "provenance": {}, **(read_json(root / "results.json") or {})}
    ingest, sync_s = _summary(root, "ingest"), _summary(root, "sync")
    run = {"run_id": r.get("run_id", root.name), "description": "", "vehicle": None, "train_speed_kmh": None,
           "leeward_side": "right", "sources": {}, **ingest.get("results", {}).get("run", {})}
    limits = (r.get("safety") or {}).get("limits", {"D": 0.8, "derailment": 0.8, "unloading": 0.65})
    models = [m for m in MODEL_ORDER if m in (r.get("fits") or {})]
    figs = run_figures(root, r, run.get("leeward_side", "right"), limits, models)
    quality = {"sources": ingest.get("results", {}).get("quality", {}),
               "sync": sync_s.get("results", {}).get("quality", {})}
    stages = [{"name": st, "version": s.get("version"), "params": s.get("params", {})}
              for st in ("ingest", "sync", "filter", "spectrum", "fit") if (s := _summary(root, st))]
    return Document(
        title=f"Crosswind field test — run {run['run_id']}",
        meta=[run.get("description") or "no description",
              f"vehicle {run.get('vehicle') or '–'} · nominal speed {num(run.get('train_speed_kmh'))} km/h · "
              f"leeward side {run.get('leeward_side')}"],
        status=r["status"],
        sections=[
            _summary_section(r, run),
            _quality_section(r, quality, figs),
            Section("histories", "Time histories", [figure_or_note(
                figs["time_histories"], f"Low-passed roll, lateral, D with the ±{num(limits['D'])} limit, and the "
                "larger Q/P of the two wheels where logged.")]),
            _spectra_section(r, figs),
            _fit_section(r, models, figs),
            _peaks_section(r, models, figs),
            _analytic_section(r, models),
            _safety_section(r, limits),
            _provenance_section(r, stages),
        ],
        generated=now(), version=__version__)
