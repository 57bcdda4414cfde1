"""The stage store's Parquet tables, and the hand-off that gives them to the next stage in memory.

A table is written with :func:`write_table` (or, in blocks, with
:class:`~fieldtest.io.blocks.TableWriter`): atomically, as every file of the store
(:func:`~fieldtest.io.store.atomic_file`), and with its fieldtest metadata as JSON in the
file's key-value metadata. The process keeps what it wrote (:data:`HELD`), so a later stage
in the same process takes it from memory rather than reading the file back; inside the
runner the file itself is written behind the stage (:mod:`fieldtest.io.behind`).
"""

from __future__ import annotations

import itertools
import json
import os
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from fieldtest.errors import StageError
from fieldtest.io import behind
from fieldtest.io.arrow import arrow_table, column_array
from fieldtest.io.store import atomic_file, dumps_json

META_KEY = b"fieldtest"


class _Held:
    """The tables this process wrote last, for the next stage to take without reading them back.

    Each entry is exactly what reading the file gives (the arrays as Parquet stores them,
    read-only; the metadata through JSON). It is valid while the file on disk is the one
    written (its size, modification time and inode), and while that file is still being
    written behind the stage (:mod:`fieldtest.io.behind`). The oldest entries go once the
    held arrays pass ``budget_bytes``, so the hand-off never holds more than that.
    """

    def __init__(self, budget_bytes: int) -> None:
        self.budget_bytes = budget_bytes
        # name -> [stat (None while the file is written behind), arrays, meta]
        self.entries: dict[str, list] = {}
        self._lock = threading.Lock()  # the writer thread marks its files written

    @staticmethod
    def _name(path: Path) -> str:
        return str(path.resolve())

    @staticmethod
    def _stat(path: Path) -> tuple:
        st = path.stat()
        return st.st_size, st.st_mtime_ns, st.st_ino

    def put(self, path: Path, arrays: dict[str, np.ndarray], meta: dict, *, written: bool = True) -> None:
        """Hold ``arrays`` as the table at ``path``: written there (``written``), or being written behind."""
        name, stat = self._name(path), self._stat(path) if written else None
        size = sum(a.nbytes for a in arrays.values())
        with self._lock:
            self.entries.pop(name, None)
            if size > self.budget_bytes:
                return
            self.entries[name] = [stat, arrays, meta]
            while sum(a.nbytes for _, arrs, _ in self.entries.values() for a in arrs.values()) > self.budget_bytes:
                self.entries.pop(next(iter(self.entries)))

    def settled(self, path: Path, arrays: dict[str, np.ndarray]) -> None:
        """``arrays`` are written to ``path`` behind the stage: they hold from now on as the file written."""
        name = self._name(path)
        with self._lock:
            entry = self.entries.get(name)
            if entry is not None and entry[1] is arrays:  # else let go already, or a later table took its place
                entry[0] = self._stat(path)

    def drop(self, path: Path) -> None:
        """Let go of the table at ``path``."""
        with self._lock:
            self.entries.pop(self._name(path), None)

    def forget(self, folder: Path) -> None:
        """Drop what is held of the files under ``folder`` (a run whose stages are done)."""
        import pyarrow as pa

        prefix = str(folder.resolve()) + os.sep
        with self._lock:
            for name in [n for n in self.entries if n.startswith(prefix)]:
                del self.entries[name]
        # tables read back from their files live in Arrow's memory pool, which keeps what is freed
        # for its next allocation: given back, the memory is there for NumPy's arrays too
        pa.default_memory_pool().release_unused()

    def get(self, path: Path, columns: list[str] | None) -> tuple[dict[str, np.ndarray], dict] | None:
        name = self._name(path)
        with self._lock:
            entry = self.entries.get(name)
            if entry is None or (columns is not None and not set(columns) <= entry[1].keys()):
                return None
            stat, held, meta = entry
        if stat is not None:
            try:
                if self._stat(path) != stat:
                    return None
            except OSError:
                return None
        arrays = dict(held) if columns is None else {c: held[c] for c in columns}  # the caller's own dict
        return arrays, json.loads(json.dumps(meta))


#: What the stages of a run in this process hand each other (see :class:`_Held`).
HELD = _Held(budget_bytes=256 * 2**20)


#: Rows per Parquet row group: about 8 minutes at 260 Hz, so a block read touches little more than it needs.
ROW_GROUP = 2**17


def write_table(path: Path, columns: Mapping[str, np.ndarray], meta: Mapping[str, Any], *,
                hashed: bool = True) -> None:
    """Write equal-length arrays as a Parquet table with ``meta`` as JSON in its metadata.

    The process keeps what it wrote (:data:`HELD`), so a later stage in the same process
    reads it from memory; the file is written all the same, for the lock record and for
    runs in other processes (behind the stage, in the runner: :mod:`fieldtest.io.behind`).
    """
    write_arrays(path, as_read(arrow_table(columns)), meta, hashed=hashed)


def write_arrays(path: Path, arrays: dict[str, np.ndarray], meta: Mapping[str, Any], *, hashed: bool = True,
                 blocks: list[int] | None = None) -> None:
    """Write read-only arrays of this process's own (as :func:`as_read` gives them) as the table at ``path``.

    ``blocks``: the rows at which the blocks the table was made of start, and its length; each
    block goes into row groups of its own (:func:`parquet_writer`). The arrays are held for the
    next stage (:data:`HELD`) at once. Inside :func:`~fieldtest.io.behind.writing_behind` the
    file of an artefact (``hashed``) is written on the writer thread, and this returns before it
    is; otherwise, here.
    """
    meta_json = dumps_json(meta)
    n = len(next(iter(arrays.values()))) if arrays else 0
    bounds = blocks or [0, n]

    def write() -> None:
        table = arrow_table(arrays)
        with atomic_file(path, hashed=hashed) as fh:
            writer = parquet_writer(fh, table.schema)
            for a, b in itertools.pairwise(bounds):
                writer.write_table(table.slice(a, b - a), row_group_size=ROW_GROUP)
            close_table(writer, meta_json)

    if not (hashed and behind.active()):
        write()
        HELD.put(path, arrays, json.loads(meta_json))
        return
    HELD.put(path, arrays, json.loads(meta_json), written=False)

    def write_behind() -> None:
        write()  # a failure is raised by behind.settle; what is held of the stage goes then
        HELD.settled(path, arrays)

    behind.submit(path, write_behind, nbytes=sum(a.nbytes for a in arrays.values()), budget_bytes=HELD.budget_bytes)


def parquet_writer(fh: BinaryIO, schema):
    """The Parquet writer of every table: blocks go in with ``write_table(block, row_group_size=ROW_GROUP)``,
    and :func:`close_table` ends it."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    # lz4 and no dictionary pages: intermediate artefacts are written and read once per
    # stage, and measured floats never repeat enough for a dictionary (trying one costs 2.5x).
    # Float columns are split into byte streams first (Parquet's BYTE_STREAM_SPLIT: byte k of
    # every value in stream k): the sign-and-exponent bytes, which a slowly varying signal
    # repeats, then sit side by side for lz4, and an hour's tables are a fifth to a quarter
    # smaller, for the same writing time and faster digests. Lossless: the same bits read back.
    floats = [f.name for f in schema if pa.types.is_floating(f.type)]
    return pq.ParquetWriter(fh, schema, compression="lz4", use_dictionary=False,
                            use_byte_stream_split=floats or False)


def close_table(writer, meta_json: str) -> None:
    """Put the fieldtest metadata into the footer of a :func:`parquet_writer`'s table, and close it."""
    writer.add_key_value_metadata({META_KEY.decode(): meta_json})
    writer.close()


def remove_table(path: Path) -> None:
    """Remove a table a stage wrote and then found bad: once its write behind the stage is over, and
    from the hand-off."""
    behind.wait(path)
    path.unlink(missing_ok=True)
    HELD.drop(path)


def as_read(table) -> dict[str, np.ndarray]:
    """The table's columns as Parquet gives them back: own, read-only copies."""
    out = {}
    for name in table.column_names:
        a = np.array(column_array(table.column(name)), copy=True)
        a.flags.writeable = False
        out[name] = a
    return out


def hold(paths: list[Path]) -> None:
    """Read the Parquet artefacts ``paths`` whole into the hand-off (:data:`HELD`), if together they fit its budget.

    For tables a library wrote by name (polars' streaming CSV sink): the later stages of this
    process then take them from memory, as they take a table written with :func:`write_table`,
    and each is read from disk once, here. All or none: a run's tables that together pass the
    budget (a log of a few hours), or hold a column of no fixed width, are read back block by
    block, and hold nothing.
    """
    import pyarrow.parquet as pq

    size = 0
    for path in paths:
        f = pq.ParquetFile(path)
        try:  # each column as NumPy holds it: the width of its Arrow type (booleans as bytes)
            size += f.metadata.num_rows * sum(max(field.type.bit_width // 8, 1) for field in f.schema_arrow)
        except ValueError:  # a column of no fixed width (text): its size in memory is not known
            return
    if not paths or size > HELD.budget_bytes:
        return
    for path in paths:
        arrays, meta = read_table(path)
        for a in arrays.values():
            a.flags.writeable = False  # as every held table: a stage cannot change what the next one reads
        HELD.put(path, arrays, meta)


def read_table(path: Path, columns: list[str] | None = None) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Read a Parquet artefact: its columns as arrays and its fieldtest metadata (from memory when held)."""
    import pyarrow.parquet as pq

    held = HELD.get(path, columns)
    if held is not None:
        return held
    behind.wait(path)
    if not path.is_file():
        raise StageError("artefact is missing; run the stage that writes it first", file=str(path))
    table = pq.ParquetFile(path).read(columns=columns)  # not pq.read_table, whose dataset layer imports pandas
    arrays = {name: column_array(table.column(name)) for name in table.column_names}
    return arrays, read_table_meta(path)


def read_table_meta(path: Path) -> dict[str, Any]:
    """The fieldtest metadata of a Parquet artefact, without reading its data."""
    import pyarrow.parquet as pq

    behind.wait(path)
    # the file's key-value metadata: pyarrow and polars (sink_parquet) both write it there
    raw = (pq.read_metadata(path).metadata or {}).get(META_KEY, b"{}")
    return json.loads(raw)


__all__ = [
    "HELD",
    "META_KEY",
    "ROW_GROUP",
    "as_read",
    "close_table",
    "hold",
    "parquet_writer",
    "read_table",
    "read_table_meta",
    "remove_table",
    "write_arrays",
    "write_table",
]
