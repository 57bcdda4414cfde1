"""The stage store: every artefact a stage writes under ``OUT/<run_id>/``.

Every file is written atomically: to a temporary file in the same folder, flushed and
fsynced, then moved over the target with :func:`os.replace`. An interrupted write leaves
either the old file or nothing, never a half-written file that looks complete.
"""

from __future__ import annotations

import contextlib
import glob
import json
import os
import shutil
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from fieldtest.errors import StageError
from fieldtest.io.arrow import arrow_table, column_array
from fieldtest.io.digest import HashingFile

META_KEY = b"fieldtest"


def _file_mode() -> int:
    # mkstemp makes 0600 files; outputs get the usual 0666 & ~umask instead.
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


_MODE = _file_mode()


def remove_temporaries(folder: Path, *, recursive: bool = True) -> list[Path]:
    """Remove, under ``folder`` (or in it alone), the temporary files of writes that were killed; return them.

    Only for a folder no live process is writing into (its writers were stopped, and the
    output lock is held).
    """
    pattern = ".*.*.tmp*"  # the names atomic_path and scratch_folder give their temporary files and folders
    # listed before any is removed: a walk must not meet a folder it saw removed
    return [tmp for tmp in list(folder.rglob(pattern) if recursive else folder.glob(pattern)) if _remove(tmp)]


def _remove(tmp: Path) -> bool:
    """Remove a temporary file, or a temporary folder with what it holds; whether there was one."""
    if tmp.is_dir() and not tmp.is_symlink():
        shutil.rmtree(tmp, ignore_errors=True)
        return True
    try:
        tmp.unlink()
    except (FileNotFoundError, IsADirectoryError):
        return False
    return True


def _remove_stale(path: Path, suffix: str) -> None:
    """Remove what a killed write of ``path`` left beside it: ``.<name>.*.tmp<suffix>``."""
    for stale in path.parent.glob(f".{glob.escape(path.name)}.*.tmp{glob.escape(suffix)}"):
        _remove(stale)


@contextlib.contextmanager
def scratch_folder(path: Path) -> Iterator[Path]:
    """A temporary folder beside ``path`` for the files a library makes on the way to it; removed after.

    For Typst, which typesets a PDF from files, and asammdf, which reads an unfinalized MDF4
    from a finalized copy. It is named as :func:`atomic_path` names its temporary files, and
    lies in the output folder rather than in the system's temporary folder: the folder a killed
    process left behind is removed by the next scratch folder for the same ``path``, or by
    :func:`remove_temporaries`.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    _remove_stale(path, "")
    with tempfile.TemporaryDirectory(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent,
                                     ignore_cleanup_errors=True) as tmp:
        yield Path(tmp)


@contextlib.contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """A temporary path beside ``path``; once the block succeeds it is fsynced and replaces it.

    For libraries that insist on writing to a path name (asammdf). On any error the
    temporary file is removed and ``path`` is left as it was.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    # a write that was killed left its temporary file behind: this write replaces it
    _remove_stale(path, path.suffix)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=f".tmp{path.suffix}", dir=path.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        with tmp.open("rb+") as fh:
            os.fsync(fh.fileno())
        os.chmod(tmp, _MODE)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


@contextlib.contextmanager
def atomic_file(path: Path, *, hashed: bool = True) -> Iterator[BinaryIO]:
    """A binary file object whose contents replace ``path`` once the block succeeds.

    With ``hashed`` (not for a temporary table), what is written is hashed on the way out
    (:class:`~fieldtest.io.digest.HashingFile`), so the file's digest is known without
    reading it back.
    """
    with atomic_path(path) as tmp, tmp.open("wb") as raw:
        fh = HashingFile(raw) if hashed else raw
        yield fh
    if hashed:
        fh.remember(path)


def write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_file(path) as fh:
        fh.write(data)


def _default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "isoformat"):
        return obj.isoformat()
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def _finite(obj: Any) -> Any:
    """JSON has no NaN: a value that could not be computed is null."""
    if isinstance(obj, float | np.floating):
        return float(obj) if np.isfinite(obj) else None
    if isinstance(obj, Mapping):
        return {str(k): _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    return obj


def dumps_json(obj: Any) -> str:
    """Deterministic, human-readable JSON with NaN mapped to null."""
    return json.dumps(_finite(obj), indent=2, sort_keys=False, default=_default, allow_nan=False) + "\n"


def write_json(path: Path, obj: Any) -> None:
    """Write ``obj`` as JSON to ``path`` atomically."""
    write_bytes(path, dumps_json(obj).encode("utf-8"))


def read_json(path: Path) -> Any:
    """Read a JSON artefact."""
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise StageError("artefact is missing; run the stage that writes it first", file=str(path)) from exc
    except json.JSONDecodeError as exc:
        raise StageError(f"artefact is not valid JSON: {exc}", file=str(path)) from exc


class _Held:
    """The tables this process wrote last, for the next stage to take without reading them back.

    Each entry is exactly what reading the file would give (the arrays as Parquet stores
    them, read-only; the metadata through JSON), valid while the file on disk is the one
    written (its size, modification time and inode). The oldest entries go once the held
    arrays pass ``budget_bytes``, so the hand-off never holds more than that.
    """

    def __init__(self, budget_bytes: int) -> None:
        self.budget_bytes = budget_bytes
        self.entries: dict[str, tuple[tuple, dict[str, np.ndarray], dict]] = {}

    @staticmethod
    def _key(path: Path) -> tuple[str, tuple]:
        st = path.stat()
        return str(path.resolve()), (st.st_size, st.st_mtime_ns, st.st_ino)

    def put(self, path: Path, arrays: dict[str, np.ndarray], meta: dict) -> None:
        name, stat = self._key(path)
        size = sum(a.nbytes for a in arrays.values())
        self.entries.pop(name, None)
        if size > self.budget_bytes:
            return
        self.entries[name] = (stat, arrays, meta)
        while sum(a.nbytes for _, arrs, _ in self.entries.values() for a in arrs.values()) > self.budget_bytes:
            self.entries.pop(next(iter(self.entries)))

    def forget(self, folder: Path) -> None:
        """Drop what is held of the files under ``folder`` (a run whose stages are done)."""
        prefix = str(folder.resolve()) + os.sep
        for name in [n for n in self.entries if n.startswith(prefix)]:
            del self.entries[name]

    def get(self, path: Path, columns: list[str] | None) -> tuple[dict[str, np.ndarray], dict] | None:
        try:
            name, stat = self._key(path)
        except OSError:
            return None
        entry = self.entries.get(name)
        if entry is None or entry[0] != stat or (columns is not None and not set(columns) <= entry[1].keys()):
            return None
        arrays = dict(entry[1]) if columns is None else {c: entry[1][c] for c in columns}  # the caller's own dict
        return arrays, json.loads(json.dumps(entry[2]))


#: What the stages of a run in this process hand each other (see :class:`_Held`).
HELD = _Held(budget_bytes=256 * 2**20)


def write_table(path: Path, columns: Mapping[str, np.ndarray], meta: Mapping[str, Any], *,
                hashed: bool = True) -> None:
    """Write equal-length arrays as a Parquet table with ``meta`` as JSON in its metadata.

    The process keeps what it wrote (:data:`HELD`), so a later stage in the same process
    reads it from memory; the file is written all the same, for the lock record and for
    runs in other processes.
    """
    import pyarrow.parquet as pq

    table = arrow_table(columns)
    meta_json = dumps_json(meta)
    table = table.replace_schema_metadata({META_KEY: meta_json.encode("utf-8")})
    with atomic_file(path, hashed=hashed) as fh:
        # lz4 and no dictionary pages: intermediate artefacts are written and read once per
        # stage, and measured floats never repeat enough for a dictionary (trying one costs 2.5x)
        pq.write_table(table, fh, compression="lz4", use_dictionary=False)
    HELD.put(path, as_read(table), json.loads(meta_json))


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
    if not path.is_file():
        raise StageError("artefact is missing; run the stage that writes it first", file=str(path))
    table = pq.ParquetFile(path).read(columns=columns)  # not pq.read_table, whose dataset layer imports pandas
    arrays = {name: column_array(table.column(name)) for name in table.column_names}
    return arrays, read_table_meta(path)


def read_table_meta(path: Path) -> dict[str, Any]:
    """The fieldtest metadata of a Parquet artefact, without reading its data."""
    import pyarrow.parquet as pq

    # the file's key-value metadata: pyarrow and polars (sink_parquet) both write it there
    raw = (pq.read_metadata(path).metadata or {}).get(META_KEY, b"{}")
    return json.loads(raw)


class RunStore:
    """Paths of one run's artefacts: ``OUT/<run_id>/<stage>/<name>``."""

    def __init__(self, out: Path, run_id: str) -> None:
        self.root = out / run_id
        self.run_id = run_id

    def path(self, stage: str, name: str) -> Path:
        return self.root / stage / name

    @property
    def results_path(self) -> Path:
        return self.root / "results.json"

    def summary_path(self, stage: str) -> Path:
        return self.path(stage, "summary.json")

    def has_summary(self, stage: str) -> bool:
        return self.summary_path(stage).is_file()

    def write_summary(self, stage: str, summary: Mapping[str, Any]) -> None:
        write_json(self.summary_path(stage), summary)

    def read_summary(self, stage: str) -> dict[str, Any]:
        return read_json(self.summary_path(stage))

    def clear_stage(self, stage: str) -> None:
        """Remove a stage's summary first, so a half-rewritten stage never counts as done."""
        with contextlib.suppress(FileNotFoundError):
            self.summary_path(stage).unlink()


__all__ = [
    "RunStore",
    "atomic_file",
    "atomic_path",
    "dumps_json",
    "hold",
    "read_json",
    "read_table",
    "read_table_meta",
    "remove_temporaries",
    "scratch_folder",
    "write_bytes",
    "write_json",
    "write_table",
]
