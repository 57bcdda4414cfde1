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
from fieldtest.io.digest import HashingFile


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
    "read_json",
    "remove_temporaries",
    "scratch_folder",
    "write_bytes",
    "write_json",
]
