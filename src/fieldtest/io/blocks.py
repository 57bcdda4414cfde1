"""Parquet artefacts read and written in blocks of rows, so a long run never sits in memory whole.

A :class:`TableReader` reads any row range of an artefact, touching only the row groups
that hold it; a :class:`TableWriter` appends blocks as row groups and replaces the target
atomically when it is closed without error (an interrupted stage leaves no artefact that
looks complete). A table written in one block goes through :func:`write_table`, so it is
also handed to the next stage in memory. A table of many blocks is handed on too while it
fits the hand-off's budget (:data:`~fieldtest.io.store.HELD`, 256 MB): an hour's tables do,
a day's do not, and those are read back block by block, so the hand-off never holds what
the block size is there to bound.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import json
import os
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from fieldtest.errors import StageError
from fieldtest.io.arrow import arrow_table, column_array
from fieldtest.io.store import (
    HELD,
    META_KEY,
    as_read,
    atomic_file,
    dumps_json,
    read_table_meta,
    write_table,
)
from fieldtest.io.worker_thread import WorkerThread

#: Rows per Parquet row group of a table written in blocks: about 8 minutes at 260 Hz, so a
#: block read touches little more than it needs.
ROW_GROUP = 2**17

#: The thread for the fsyncs of tables still being written (it waits on the disk, not the CPU).
_DISK = WorkerThread("fieldtest-fsync")


class TableReader:
    """Row ranges of one Parquet artefact (from memory when this process holds it whole)."""

    def __init__(self, path: Path) -> None:
        import pyarrow.parquet as pq

        if not path.is_file():
            raise StageError("artefact is missing; run the stage that writes it first", file=str(path))
        self.path = path
        self.meta = read_table_meta(path)
        self._file = pq.ParquetFile(path, pre_buffer=False)
        md = self._file.metadata
        self.n_rows = md.num_rows
        self.columns = self._file.schema_arrow.names
        sizes = [md.row_group(i).num_rows for i in range(md.num_row_groups)]
        self._starts = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)

    def read(self, columns: list[str], start: int = 0, stop: int | None = None) -> dict[str, np.ndarray]:
        """Rows ``[start, stop)`` of ``columns`` as float or bool arrays (own copies when sliced)."""
        stop = self.n_rows if stop is None else min(stop, self.n_rows)
        start = max(0, start)
        held = HELD.get(self.path, columns)
        if held is not None:
            if start == 0 and stop == self.n_rows:
                return held[0]
            return {c: np.array(a[start:stop]) for c, a in held[0].items()}
        if stop <= start:
            return {c: np.empty(0) for c in columns}
        first = int(np.searchsorted(self._starts, start, side="right") - 1)
        last = int(np.searchsorted(self._starts, stop, side="left"))
        import pyarrow as pa

        pa.default_memory_pool().release_unused()
        table = self._file.read_row_groups(list(range(first, last)), columns=columns)
        offset = start - int(self._starts[first])
        table = table.slice(offset, stop - start)
        return {c: column_array(table.column(c)) for c in columns}

    def rows_between(self, t0: float, t1: float, *, column: str = "time_s") -> tuple[int, int]:
        """``[i, j)``: the rows whose ``column`` (increasing) lies in ``[t0, t1]``, read one row group at a time."""
        i = None
        for k in range(len(self._starts) - 1):
            a, b = int(self._starts[k]), int(self._starts[k + 1])
            t = self.read([column], a, b)[column]
            if t.size == 0 or t[-1] < t0:
                continue
            if i is None:
                i = a + int(np.searchsorted(t, t0, side="left"))
            if t[-1] > t1:
                return i, a + int(np.searchsorted(t, t1, side="right"))
        return (self.n_rows, self.n_rows) if i is None else (i, self.n_rows)

    def column_blocks(self, column: str, block: int, *, overlap: int = 0) -> Iterator[tuple[int, np.ndarray]]:
        """``(start, values)`` of one column in blocks, each extended by ``overlap`` rows to the right."""
        for a in range(0, self.n_rows, block):
            yield a, self.read([column], a, a + block + overlap)[column]


class TableWriter:
    """Blocks of equal-length columns appended to a Parquet artefact with ``meta`` in its metadata.

    Use as a context manager; :meth:`write` takes one block. A table that ends as a single
    block is written with :func:`write_table` (and so handed on in memory); one of many
    blocks is handed on when all of them fit the hand-off's budget. Metadata may be
    completed after the blocks (``writer.meta.update(...)``): it is written when the table closes.
    A temporary table, which no lock record lists, is written with ``hashed=False``: no digest.
    """

    def __init__(self, path: Path, meta: Mapping[str, Any], *, hashed: bool = True) -> None:
        self.path = path
        self.hashed = hashed
        self.meta = dict(meta)
        self._first: dict[str, np.ndarray] | None = None
        self._writer = None
        self._stack = contextlib.ExitStack()
        self.n_rows = 0
        self._held: list[dict[str, np.ndarray]] | None = []  # copies of the blocks, while they fit HELD's budget
        self._held_bytes = 0
        self._fh = None
        self._flushing: cf.Future | None = None

    def __enter__(self) -> TableWriter:
        return self

    def write(self, columns: Mapping[str, np.ndarray]) -> None:
        cols = {k: np.asarray(v) for k, v in columns.items()}
        self.n_rows += len(next(iter(cols.values()))) if cols else 0
        if self._first is None and self._writer is None:
            self._first = cols  # held back: it may be the only block
            return
        if self._writer is None:
            self._open(self._first)
            self._first = None
        self._append(cols)

    def _open(self, first: dict[str, np.ndarray]) -> None:
        import pyarrow.parquet as pq

        self._fh = self._stack.enter_context(atomic_file(self.path, hashed=self.hashed))
        # the fieldtest metadata goes into the footer at close, once the stage has completed it
        self._writer = pq.ParquetWriter(self._fh, arrow_table(first).schema, compression="lz4", use_dictionary=False)
        self._append(first)

    def _append(self, cols: dict[str, np.ndarray]) -> None:
        table = arrow_table(cols)
        self._writer.write_table(table, row_group_size=ROW_GROUP)
        self._write_behind()
        if self._held is not None:
            self._held_bytes += sum(a.nbytes for a in cols.values())
            if self._held_bytes <= HELD.budget_bytes:
                self._held.append(as_read(table))
            else:
                self._held = None  # too large to hand on: later stages read it back in blocks

    def _write_behind(self) -> None:
        """Start putting the blocks written so far on the disk, on the fsync thread, while the stage goes on.

        The fsync with which :func:`~fieldtest.io.store.atomic_file` closes the table (its
        durability, unchanged) then waits for the last blocks only, not for the whole table.
        One fsync at a time: a block written while one runs goes with the next.
        """
        if self._flushing is not None:
            if not self._flushing.done():
                return
            self._flushing.result()  # a disk error is reported once: here, not lost to the fsync at close
        self._fh.flush()
        self._flushing = _DISK.submit(os.fsync, self._fh.fileno())

    def _settled(self) -> None:
        """Wait for the fsync under way (the file must not close under it); raise its error."""
        flushing, self._flushing = self._flushing, None
        if flushing is not None:
            flushing.result()

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            with contextlib.suppress(OSError):
                self._settled()
            if self._writer is not None:
                self._writer.close()
            self._stack.__exit__(exc_type, exc, tb)  # atomic_file sees the error: it removes the temporary file
            return
        with self._stack:
            if self._writer is None:
                write_table(self.path, self._first or {}, self.meta, hashed=self.hashed)
                return
            meta_json = dumps_json(self.meta)
            self._writer.add_key_value_metadata({META_KEY.decode(): meta_json})
            self._writer.close()
            self._settled()  # before atomic_file's own fsync, and before it closes the file
        if self._held:
            blocks, self._held = self._held, None
            arrays = {}
            for name in list(blocks[0]):
                arrays[name] = np.concatenate([b.pop(name) for b in blocks])
                arrays[name].flags.writeable = False
            HELD.put(self.path, arrays, json.loads(meta_json))


__all__ = ["ROW_GROUP", "TableReader", "TableWriter"]
