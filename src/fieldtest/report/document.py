"""The report model: one document that both the HTML and the PDF are rendered from.

A :class:`Document` is a title, a few lines of metadata and numbered sections of blocks
(tables, figures, paragraphs, lists). The run and campaign reports build one from the
stored stage outputs; the HTML template and the Typst template each walk it the same way,
so the two carry the same sections, numbers and figures by construction. Every string in
it is plain text: the HTML escapes it, and Typst receives it as data (JSON), never as
markup.
"""

from __future__ import annotations

import base64
from dataclasses import asdict, dataclass, field
from typing import Literal

import numpy as np

CellStyle = Literal["", "head", "num", "ok", "failed", "pre"]


def num(value, digits: int = 4) -> str:
    """A number for a table: significant digits, and an en dash for nothing."""
    if value is None or (isinstance(value, float) and not np.isfinite(value)):
        return "–"
    if isinstance(value, bool | str | int):
        return str(value)
    return f"{value:.{digits}g}"


def short_time(seconds) -> str:
    """A short time in words: in milliseconds below a second, else in seconds (3 digits); an en dash for nothing."""
    if seconds is None:
        return "–"
    return f"{num(seconds, 3)} s" if seconds >= 1.0 else f"{num(seconds * 1e3, 3)} ms"


#: The sync methods of results.json as a reader of the report names them.
SYNC_METHODS = {"shared": "one clock (shared)", "pulse": "sync pulse", "xcorr": "cross-correlation",
                "start": "start stamps"}


def sync_method(key: str | None) -> str:
    """A sync method in words, as both reports name it; the key itself if it is new, an en dash for none."""
    return "–" if key is None else SYNC_METHODS.get(key, key)


def interval(ci, digits: int = 4) -> str:
    return f"[{num(ci[0], digits)}, {num(ci[1], digits)}]" if ci else "–"


@dataclass(frozen=True)
class Cell:
    text: str
    style: CellStyle = ""
    span: int = 1
    href: str | None = None  # a sibling report, in the HTML


def cells(*values, style: CellStyle = "") -> list[Cell]:
    """A row: strings as they are, a :class:`Cell` kept, anything else through :func:`num`."""
    return [v if isinstance(v, Cell) else Cell(v if isinstance(v, str) else num(v), style) for v in values]


def numeric(*texts: str) -> list[Cell]:
    """Cells of numbers already formatted: right-aligned."""
    return [Cell(t, "num") for t in texts]


@dataclass(frozen=True)
class Image:
    """A figure drawn once: SVG for few points, PNG at print resolution for many."""

    kind: Literal["svg", "png"]
    data: bytes

    def html(self) -> str:
        if self.kind == "svg":
            text = self.data.decode("utf-8")
            return text[text.index("<svg"):]  # inline: drop the XML prologue
        return f'<img alt="" src="data:image/png;base64,{base64.b64encode(self.data).decode("ascii")}">'


@dataclass
class Table:
    rows: list[list[Cell]]
    header: list[str] | None = None
    kind: str = "table"


@dataclass
class Figure:
    image: Image | None
    caption: str
    kind: str = "figure"


@dataclass
class Paragraph:
    text: str
    note: bool = False
    kind: str = "paragraph"


@dataclass
class Items:
    """A list; each item an optional bold lead and its text."""

    items: list[tuple[str, str]]
    warnings: bool = False
    kind: str = "items"


@dataclass
class Heading:
    text: str
    kind: str = "heading"


Block = Table | Figure | Paragraph | Items | Heading


@dataclass
class Section:
    id: str
    title: str
    blocks: list[Block] = field(default_factory=list)


@dataclass
class Document:
    title: str  # also the running page header
    meta: list[str]
    status: str | None
    sections: list[Section]
    generated: str
    version: str

    def figures(self) -> list[Figure]:
        return [b for s in self.sections for b in s.blocks if isinstance(b, Figure) and b.image is not None]

    def as_data(self, image_names: dict[int, str]) -> dict:
        """The document as JSON-able data for the Typst template, images replaced by file names."""

        def block(b: Block) -> dict:
            if isinstance(b, Figure):
                return {"kind": "figure", "caption": b.caption,
                        "image": image_names.get(id(b.image)) if b.image is not None else None}
            d = asdict(b)
            if isinstance(b, Items):
                d["items"] = [list(item) for item in b.items]
            return d

        return {"title": self.title, "meta": self.meta, "status": self.status, "generated": self.generated,
                "version": self.version,
                "sections": [{"id": s.id, "title": s.title, "blocks": [block(b) for b in s.blocks]}
                             for s in self.sections]}
