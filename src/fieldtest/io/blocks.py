"""Parquet artefacts read and written in blocks of rows, so a long run never sits in memory whole.

A :class:`TableReader` reads any row range of an artefact, touching only the row groups
that hold it; a :class:`TableWriter` appends blocks as row groups and replaces the target
atomically when it is closed without error (an interrupted stage leaves no artefact that
looks complete). A table whose blocks together fit the hand-off's budget
(:data:`~fieldtest.io.tables.HELD`, 256 MB: an hour's tables do, a day's do not) is handed to
the next stage in memory, and its file is written when it closes (behind the stage, in the
runner). A longer one goes to its file block by block and is read back block by block, so
the hand-off never holds what the block size is there to bound.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import itertools
import os
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from fieldtest.errors import StageError
from fieldtest.io import behind
from fieldtest.io.arrow import arrow_table, column_array
from fieldtest.io.store import atomic_file, dumps_json
from fieldtest.io.tables import (
    HELD,
    ROW_GROUP,
    as_read,
    close_table,
    parquet_writer,
    read_table_meta,
    write_arrays,
)
from fieldtest.io.worker_thread import WorkerThread

#: The thread for the fsyncs of tables still being written (it waits on the disk, not the CPU).
_DISK = WorkerThread("fieldtest-fsync")


class TableReader:
    """Row ranges of one Parquet artefact (from memory when this process holds it whole)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._file = None
        held = HELD.get(path, None)
        if held is not None:  # its file may still be being written behind the stage that wrote it
            arrays, self.meta = held
            self.columns = list(arrays)
            self.n_rows = len(next(iter(arrays.values()))) if arrays else 0
            return
        self._open()
        self.meta = read_table_meta(path)
        self.n_rows = self._file.metadata.num_rows
        self.columns = self._file.schema_arrow.names

    def _open(self) -> None:
        import pyarrow.parquet as pq

        behind.wait(self.path)
        if not self.path.is_file():
            raise StageError("artefact is missing; run the stage that writes it first", file=str(self.path))
        self._file = pq.ParquetFile(self.path, pre_buffer=False)
        md = self._file.metadata
        sizes = [md.row_group(i).num_rows for i in range(md.num_row_groups)]
        self._starts = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)

    def read(self, columns: list[str], start: int = 0, stop: int | None = None) -> dict[str, np.ndarray]:
        """Rows ``[start, stop)`` of ``columns`` as float or bool arrays, not to be written into.

        From a table held in memory they are read-only views of it (no copy); from the file,
        what Parquet gives back (read-only views of its numbers).
        """
        stop = self.n_rows if stop is None else min(stop, self.n_rows)
        start = max(0, start)
        held = HELD.get(self.path, columns)
        if held is not None:
            if start == 0 and stop == self.n_rows:
                return held[0]
            return {c: a[start:stop] for c, a in held[0].items()}
        if stop <= start:
            return {c: np.empty(0) for c in columns}
        if self._file is None:  # held when this reader was made, and let go since
            self._open()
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
        # a table held in memory is looked at in blocks of ROW_GROUP rows
        starts = self._starts.tolist() if self._file is not None else [*range(0, self.n_rows, ROW_GROUP), self.n_rows]
        for a, b in itertools.pairwise(starts):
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

    Use as a context manager; :meth:`write` takes one block. While the blocks together fit the
    hand-off's budget they are kept (copies, read-only) and the table is written when it closes,
    with :func:`~fieldtest.io.tables.write_arrays`: handed on in memory, and behind the stage
    inside the runner. A longer table is written to its file block by block from the block that
    passes the budget on, and later stages read it back in blocks. Metadata may be completed
    after the blocks (``writer.meta.update(...)``): it is written when the table closes.
    A temporary table, which no lock record lists, is written with ``hashed=False``: no digest.
    """

    def __init__(self, path: Path, meta: Mapping[str, Any], *, hashed: bool = True) -> None:
        self.path = path
        self.hashed = hashed
        self.meta = dict(meta)
        self.n_rows = 0
        self._blocks: list[dict[str, np.ndarray]] | None = []  # copies of the blocks, while they fit HELD's budget
        self._bytes = 0
        self._writer = None
        self._stack = contextlib.ExitStack()
        self._fh = None
        self._flushing: cf.Future | None = None

    def __enter__(self) -> TableWriter:
        return self

    def write(self, columns: Mapping[str, np.ndarray]) -> None:
        cols = {k: np.asarray(v) for k, v in columns.items()}
        self.n_rows += len(next(iter(cols.values()))) if cols else 0
        table = arrow_table(cols)
        if self._blocks is not None:
            self._bytes += sum(a.nbytes for a in cols.values())
            if self._bytes <= HELD.budget_bytes:
                self._blocks.append(as_read(table))
                return
            # too long to hand on: the blocks so far go to the file, and every block after them
            blocks, self._blocks = self._blocks, None
            self._open(table.schema)
            while blocks:
                self._append(arrow_table(blocks.pop(0)))
        self._append(table)

    def _open(self, schema) -> None:
        self._fh = self._stack.enter_context(atomic_file(self.path, hashed=self.hashed))
        # the fieldtest metadata goes into the footer at close, once the stage has completed it
        self._writer = parquet_writer(self._fh, schema)

    def _append(self, table) -> None:
        self._writer.write_table(table, row_group_size=ROW_GROUP)
        self._fsync_behind()

    def _fsync_behind(self) -> None:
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

    def _fsynced(self) -> None:
        """Wait for the fsync under way (the file must not close under it); raise its error."""
        flushing, self._flushing = self._flushing, None
        if flushing is not None:
            flushing.result()

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self._blocks = None
            with contextlib.suppress(OSError):
                self._fsynced()
            if self._writer is not None:
                self._writer.close()
            self._stack.__exit__(exc_type, exc, tb)  # atomic_file sees the error: it removes the temporary file
            return
        if self._blocks is not None:
            self._write_held(self._blocks)
            return
        with self._stack:
            close_table(self._writer, dumps_json(self.meta))
            self._fsynced()  # before atomic_file's own fsync, and before it closes the file

    def _write_held(self, blocks: list[dict[str, np.ndarray]]) -> None:
        """The table of the blocks kept: one table in memory, its file written with the same row groups."""
        self._blocks = None
        if not blocks:  # no rows were written: a table of no columns
            write_arrays(self.path, {}, self.meta, hashed=self.hashed)
            return
        starts = np.cumsum([0] + [len(next(iter(b.values()))) for b in blocks]).tolist()
        arrays = {}
        for name in list(blocks[0]):
            arrays[name] = blocks[0].pop(name) if len(blocks) == 1 else np.concatenate([b.pop(name) for b in blocks])
            arrays[name].flags.writeable = False
        write_arrays(self.path, arrays, self.meta, hashed=self.hashed, blocks=starts)


__all__ = ["TableReader", "TableWriter"]
