"""One exception hierarchy for fieldtest.

Every concrete error also inherits a builtin (``ValueError``, ``OSError``, ...) so callers
that do not know fieldtest can still catch it. Errors keep structured fields (file, source,
channel, value) and pickle with them, so they cross process pools and Dask workers intact.
"""

from __future__ import annotations

from typing import Any


class FieldtestError(Exception):
    """Base class of every error fieldtest raises on purpose.

    Parameters
    ----------
    message
        A sentence a person can act on: what is wrong, the value, what was expected.
    **fields
        Structured context: ``file``, ``source``, ``signal``, ``column``, ``value``,
        ``stage``, ``hint``. Kept as attributes and in :attr:`fields`.
    """

    def __init__(self, message: str, **fields: Any) -> None:
        self.message = message
        self.fields = {k: v for k, v in fields.items() if v is not None}
        for key, value in self.fields.items():
            setattr(self, key, value)
        super().__init__(self._compose())

    def _compose(self) -> str:
        parts = []
        if "file" in self.fields:
            parts.append(str(self.fields["file"]))
        where = [
            f"{label} {self.fields[key]!r}"
            for key, label in (("source", "source"), ("signal", "signal"), ("column", "column"))
            if key in self.fields
        ]
        head = ": ".join(parts + ([", ".join(where)] if where else []))
        text = f"{head}: {self.message}" if head else self.message
        if "hint" in self.fields:
            text += (" " if text.endswith((".", "?", "!")) else ". ") + str(self.fields["hint"])
        return text

    def within(self, **context: Any) -> FieldtestError:
        """The same error with more context (file, source, ...); its own fields win."""
        return type(self)(self.message, **{**context, **self.fields})

    def __reduce__(self):
        return (_rebuild, (type(self), self.message, self.fields))


def _rebuild(cls: type[FieldtestError], message: str, fields: dict[str, Any]) -> FieldtestError:
    return cls(message, **fields)


class ConfigError(FieldtestError, ValueError):
    """A run.toml, vehicle file, scenario or parameter set is invalid."""


class IngestError(FieldtestError, ValueError):
    """A raw source cannot be read or does not hold what run.toml says it holds."""


class UnitError(IngestError):
    """A unit string is unknown or of the wrong kind for its signal."""


class CalibrationError(FieldtestError, ValueError):
    """Calibrated coefficients are not fit for the use asked of them (e.g. from runs that disagree)."""


class BusyError(FieldtestError, RuntimeError):
    """Another process is writing the same output folder (exit status 75, EX_TEMPFAIL)."""


class SignalError(FieldtestError, ValueError):
    """Arguments to a signal-processing function are out of range (e.g. cut-off ≥ Nyquist)."""


class SyncError(FieldtestError, RuntimeError):
    """The two clocks cannot be aligned."""


class StageError(FieldtestError, RuntimeError):
    """A stage cannot run, e.g. because an artefact it reads is missing."""
