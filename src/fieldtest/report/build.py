"""Render a report :class:`~fieldtest.report.document.Document` as HTML and as PDF, and write them.

The HTML comes from a Jinja2 template with autoescaping on, so every string that came from
an input file (description, run id, channel names) is escaped. The PDF is typeset by Typst
(the ``typst`` package, a self-contained compiler: no system library) from a template that
reads the document as JSON data, so such strings are text there too, never markup. Both
embed the same figures, drawn once.
"""

from __future__ import annotations

import json
import tempfile
from functools import lru_cache
from pathlib import Path

from fieldtest.io.store import scratch_folder, write_bytes
from fieldtest.report.campaign_report import campaign_document
from fieldtest.report.document import Document
from fieldtest.report.run_report import run_document

TEMPLATES = Path(__file__).parent / "templates"


@lru_cache(maxsize=1)
def _env():
    import jinja2

    return jinja2.Environment(loader=jinja2.FileSystemLoader(TEMPLATES), autoescape=jinja2.select_autoescape(
        enabled_extensions=("html", "j2"), default_for_string=True), undefined=jinja2.StrictUndefined,
        trim_blocks=True, lstrip_blocks=True)


def render_html(doc: Document) -> str:
    """The document as one self-contained HTML page (figures inline)."""
    return _env().get_template("document.html.j2").render(doc=doc)


@lru_cache(maxsize=1)
def _font_dirs() -> list[str]:
    # the fonts the figures are drawn in ship with matplotlib: the same PDF on every machine
    import matplotlib

    return [str(Path(matplotlib.get_data_path()) / "fonts" / "ttf")]


def render_pdf(doc: Document, *, scratch: Path | None = None) -> bytes:
    """The document as PDF: A4, a running header, page numbers, table headers repeated on each page.

    Typst typesets from files: the document's data, its template and its figures are written
    to ``scratch``, an empty folder the caller removes (by default a temporary folder of the
    system's, removed here).

    Raises
    ------
    RuntimeError
        When Typst cannot typeset it, with Typst's own message.
    """
    if scratch is None:
        with tempfile.TemporaryDirectory(prefix="fieldtest-pdf-") as tmp:
            return render_pdf(doc, scratch=Path(tmp))
    import typst

    names = {}
    for i, figure in enumerate(doc.figures()):
        name = f"figure-{i}.{figure.image.kind}"
        (scratch / name).write_bytes(figure.image.data)
        names[id(figure.image)] = name
    (scratch / "document.json").write_text(json.dumps(doc.as_data(names), ensure_ascii=False), encoding="utf-8")
    (scratch / "document.typ").write_bytes((TEMPLATES / "document.typ").read_bytes())
    try:
        return typst.compile(str(scratch / "document.typ"), root=str(scratch), font_paths=_font_dirs(),
                             ignore_system_fonts=True, format="pdf")
    except typst.TypstError as exc:  # pragma: no cover - a template bug, not an input problem
        raise RuntimeError(f"Typst could not typeset the PDF: {exc.message}") from exc


def _write_report(doc: Document, folder: Path, stem: str, *, pdf: bool) -> list[Path]:
    write_bytes(folder / f"{stem}.html", render_html(doc).encode("utf-8"))
    written = [folder / f"{stem}.html"]
    if pdf:
        target = folder / f"{stem}.pdf"
        # typeset in the output folder: a process killed meanwhile leaves its files where the
        # next report (or the clean-up after an interrupted pool) removes them, not in /tmp
        with scratch_folder(target) as scratch:
            data = render_pdf(doc, scratch=scratch)
        write_bytes(target, data)
        written.append(target)
    return written


def build_run_report(root: Path, *, pdf: bool = True) -> list[Path]:
    """Write ``report.html`` (and ``report.pdf``) into the run's output folder."""
    return _write_report(run_document(root), root, "report", pdf=pdf)


def build_campaign_report(out: Path, *, pdf: bool = True) -> list[Path]:
    """Write ``campaign.html`` (and ``campaign.pdf``) into the campaign's output folder."""
    return _write_report(campaign_document(out), out, "campaign", pdf=pdf)
