"""The campaign report as a :class:`~fieldtest.report.document.Document`, from campaign.json."""

from __future__ import annotations

from pathlib import Path

from fieldtest import __version__
from fieldtest.report import figures
from fieldtest.report.document import (
    Cell,
    Document,
    Paragraph,
    Section,
    Table,
    cells,
    interval,
    num,
    numeric,
    sync_method,
)
from fieldtest.report.run_report import figure_or_note, now, read_json


def _runs_section(doc: dict, out: Path) -> Section:
    rows = []
    for row in doc["runs"]:
        f = (row.get("fits") or {}).get("D3") or {}
        linked = (out / row["run_id"] / "report.html").is_file()
        rows.append(cells(row["run_id"], Cell(row["status"], "ok" if row["status"] == "ok" else "failed"),
                          sync_method((row.get("sync") or {}).get("method")),
                          *numeric(
                              num(row["dominant_hz"].get("roll"), 3), num(row["dominant_hz"].get("D"), 3),
                              num(f.get("C_per_deg"), 4), num(f.get("E_per_m"), 4), num(f.get("r2"), 4),
                              num(row.get("D_max"), 3)),
                          Cell("report", href=f"{row['run_id']}/report.html") if linked else Cell("–")))
        if row.get("error"):
            rows.append([Cell(""), Cell(row["error"], "failed", span=9)])
    return Section("runs", "Runs", [Table(rows, ["run", "status", "sync", "roll (Hz)", "D (Hz)", "C (1/deg)",
                                                 "E (1/m)", "R²", "peak |D|", "report"])])


def _pooled_section(doc: dict, coef: dict | None, figure) -> Section:
    p = (doc.get("pooled") or {}).get("D3")
    caption = ("Each run's C and E with its 95 % interval (noise and clock); band: the pooled value and its "
               "run-level interval.")
    if not p:
        return Section("pooled", "Pooled coefficients",
                       [Paragraph("No run was fitted.", note=True), figure_or_note(figure, caption)])
    rows = []
    for k in ("C_per_deg", "E_per_m", "j"):
        c = p[k]
        agree = "n/a (one run)" if c.get("agree") is None else ("yes" if c["agree"] else "no")
        rows.append(cells(k, *numeric(
            num(c["estimate"], 5), interval(c["ci95"]), num(c.get("tau2"), 3), num(c.get("i2"), 3),
            num(c.get("p_homogeneity"), 3)), agree))
    runs_agree = (doc.get("runs_agree") or {}).get("D3")
    note = (f"Pooled runs: {', '.join(p['runs'])}. Runs agree (slopes C, E): "
            f"{'not tested (one run)' if runs_agree is None else ('yes' if runs_agree else 'no')}.")
    note += "".join(f" Excluded {run}: {why}." for run, why in (doc.get("excluded_from_pooling") or {}).items())
    blocks: list = [Table(rows, ["coefficient", "pooled", "95 % interval (run level)", "τ²", "I²", "Cochran's Q p",
                                 "agree"]), Paragraph(note, note=True)]
    if coef:
        pi = coef.get("prediction_interval") or {}
        blocks.append(Paragraph(
            f"Monitoring coefficients (coefficients.json): C = {num(coef['C_per_deg'], 5)} /deg, "
            f"E = {num(coef['E_per_m'], 5)} /m, j = {num(coef['j'], 4)}; prediction interval of D̂ "
            f"[{num(pi.get('q025'), 3)}, +{num(pi.get('q975'), 3)}]."))
    blocks.append(figure_or_note(figure, caption))
    return Section("pooled", "Pooled coefficients", blocks)


def campaign_document(out: Path) -> Document:
    """The campaign report of the outputs in ``out``."""
    doc = read_json(out / "campaign.json") or {"runs": [], "pooled": {}, "runs_agree": {}, "excluded_from_pooling": {}}
    coef = read_json(out / "coefficients.json")
    figure = figures.campaign_coefficients(doc["runs"], (doc.get("pooled") or {}).get("D3")) if doc["runs"] else None
    n_ok = sum(r["status"] == "ok" for r in doc["runs"])
    return Document(
        title=f"Crosswind field test — campaign {out.name}",
        meta=[f"{len(doc['runs'])} run(s) · {n_ok} ok · {len(doc['runs']) - n_ok} failed"],
        status=None,
        sections=[_runs_section(doc, out), _pooled_section(doc, coef, figure)],
        generated=now(), version=__version__)
