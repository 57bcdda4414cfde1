"""run.toml: the metadata of one run and how to read each of its sources (docs/run-toml.md)."""

from __future__ import annotations

import datetime as dt
import re
import tomllib
import zoneinfo
from pathlib import Path, PurePosixPath, PureWindowsPath
from typing import Annotated, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, field_validator, model_validator

from fieldtest.core.signals import SOURCES, required_signals, signals_for
from fieldtest.errors import ConfigError, IngestError
from fieldtest.io.suggest import did_you_mean
from fieldtest.io.validation import validated

RUN_FILE = "run.toml"


def parse_timezone(name: str) -> dt.tzinfo:
    """An IANA zone name (``Europe/Berlin``), ``UTC``, or a fixed offset (``+02:00``) as a tzinfo.

    Raises
    ------
    ValueError
        When the name is neither (pydantic turns it into a ConfigError naming the key).
    """
    match = re.fullmatch(r"(?:UTC|GMT)?([+-])(\d{1,2}):?(\d{2})?", name.strip())
    if match:
        sign, hours, minutes = match.groups()
        delta = dt.timedelta(hours=int(hours), minutes=int(minutes or 0))
        if delta >= dt.timedelta(hours=24):
            raise ValueError(f"timezone {name!r} is more than 24 hours from UTC")
        return dt.timezone(-delta if sign == "-" else delta)
    if name.strip().upper() in ("UTC", "Z", "GMT"):
        return dt.UTC
    try:
        return zoneinfo.ZoneInfo(name.strip())
    except (zoneinfo.ZoneInfoNotFoundError, ValueError) as exc:
        raise ValueError(f"timezone {name!r} is neither an IANA zone name (such as 'Europe/Berlin') "
                         "nor an offset (such as '+02:00')") from exc


def _valid_zone(name: str) -> str:
    parse_timezone(name)
    return name


#: A time-zone key of run.toml: checked when run.toml is read, parsed where it is used.
Timezone = Annotated[str, AfterValidator(_valid_zone)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ChannelSpec(_Strict):
    """Where a canonical signal sits in a source file and in which unit.

    The physical value is ``raw × scale + offset``, in ``unit``. Without ``unit``, the unit
    the file declares for the column (a units row, a TDMS ``unit_string``, an MDF4 channel
    unit) is used; a run whose file declares none fails and asks for ``unit``.
    """

    column: str = Field(min_length=1)
    unit: str | None = Field(None, min_length=1)
    scale: float = Field(1.0, allow_inf_nan=False)
    offset: float = Field(0.0, allow_inf_nan=False)
    group: str | None = Field(None, min_length=1)

    @field_validator("scale")
    @classmethod
    def _nonzero(cls, value: float) -> float:
        if value == 0:
            raise ValueError("scale must not be 0")
        return value

    @property
    def scaled(self) -> bool:
        """Whether run.toml maps raw values to physical ones (then the file's unit is that of the raw values)."""
        return self.scale != 1.0 or self.offset != 0.0


class SourceSpec(_Strict):
    """One acquisition system's file."""

    format: Literal["csv", "parquet", "tdms", "mdf4"]
    file: str = Field(min_length=1)
    time: str | None = None
    start: dt.datetime | None = None
    delimiter: str = Field(",", min_length=1, max_length=1)
    decimal: Literal[".", ","] = "."
    skip_rows: int = Field(0, ge=0)
    units_row: bool = False
    encoding: str = "utf-8"
    comment: str | None = Field("#", max_length=1)
    time_unit: Literal["s", "ms", "us", "ns"] = "s"
    time_format: str | None = Field(None, min_length=2)
    timezone: Timezone | None = None
    nominal_rate_hz: float | None = Field(None, gt=0)
    group: str | None = None
    channels: dict[str, ChannelSpec]

    @field_validator("comment")
    @classmethod
    def _no_comment(cls, value: str | None) -> str | None:
        return value or None  # comment = "" means the file has no comment lines

    @field_validator("time_format")
    @classmethod
    def _has_directive(cls, value: str | None) -> str | None:
        if value is not None and "%" not in value:
            raise ValueError(f"time_format {value!r} has no strftime directive (such as '%d.%m.%Y %H:%M:%S.%f')")
        return value

    @field_validator("file")
    @classmethod
    def _inside_run_folder(cls, value: str) -> str:
        for pure in (PurePosixPath(value), PureWindowsPath(value)):
            if pure.is_absolute() or pure.drive or ".." in pure.parts:
                raise ValueError(f"file {value!r} must be a path inside the run folder (no '..', not absolute)")
        return value

    @model_validator(mode="after")
    def _time_given(self) -> SourceSpec:
        if self.format in ("csv", "parquet") and not self.time:
            raise ValueError(f"a {self.format} source needs 'time', the column with time in seconds")
        if self.format == "csv" and self.delimiter == self.decimal:
            raise ValueError(f"delimiter and decimal are both {self.delimiter!r}")
        if self.format != "csv":
            for key in ("units_row", "time_format"):
                if getattr(self, key) != SourceSpec.model_fields[key].default:
                    raise ValueError(f"{key!r} applies to csv sources only; a {self.format} file declares it itself")
        if self.format not in ("tdms", "mdf4"):
            grouped = [s for s, c in self.channels.items() if c.group is not None]
            if self.group is not None or grouped:
                raise ValueError(f"'group' applies to tdms and mdf4 sources only (a {self.format} file has no "
                                 "channel groups)")
        return self


class RunConfig(_Strict):
    """A parsed, validated run.toml."""

    run_id: str | None = Field(None, min_length=1, pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
    vehicle: str | None = None
    train_speed_kmh: float | None = Field(None, gt=0, lt=1000)
    leeward_side: Literal["right", "left"]
    description: str = ""
    timezone: Timezone | None = None
    sources: dict[str, SourceSpec]

    @model_validator(mode="after")
    def _sources_and_signals(self) -> RunConfig:
        for name, spec in self.sources.items():
            if name not in SOURCES:
                raise ValueError(f"unknown source [sources.{name}]. {did_you_mean(name, SOURCES)}")
            allowed = signals_for(name)
            for signal in spec.channels:
                if signal not in allowed:
                    close = did_you_mean(signal, allowed)
                    listed = "" if close.startswith("Expected") else " Valid names: " + ", ".join(allowed) + "."
                    raise ValueError(
                        f"[sources.{name}.channels] has {signal!r}, which is not a {name} signal. {close}{listed}"
                    )
        if "posture" not in self.sources:
            raise ValueError("missing section [sources.posture]: every run needs a posture log")
        return self

    def timezone_of(self, source: str) -> dt.tzinfo:
        """The zone of the naive stamps of ``source``: its own ``timezone``, else the run's, else UTC."""
        return parse_timezone(self.sources[source].timezone or self.timezone or "UTC")

    def missing_required(self, source: str) -> list[str]:
        """Required signals of ``source`` that its channel table does not map."""
        return [s for s in required_signals(source) if s not in self.sources[source].channels]


def parse_run_config(text: str, *, file: str = RUN_FILE) -> RunConfig:
    """Parse and validate the text of a run.toml.

    Raises
    ------
    ConfigError
        On TOML syntax errors and on every schema problem, each named with its key.
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"is not valid TOML: {exc}", file=file) from exc
    return validated(RunConfig, data, file=file)


def read_toml(path: Path) -> dict:
    """A TOML file as a dict, or a ConfigError that names the file and what is wrong."""
    try:
        return tomllib.loads(path.read_text(encoding="utf-8-sig"))
    except OSError as exc:
        raise ConfigError(f"cannot be read: {exc.strerror}", file=str(path)) from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(f"is not UTF-8 text (byte {exc.start})", file=str(path)) from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"is not valid TOML: {exc}", file=str(path)) from exc


def load_run_config(run_dir: Path) -> RunConfig:
    """Read ``run_dir/run.toml``."""
    path = run_dir / RUN_FILE
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"cannot be read: {exc.strerror}", file=str(path)) from exc
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"is not UTF-8 text (byte {exc.start})", file=str(path)) from exc
    return parse_run_config(text, file=str(path))


def run_id_of(run_dir: Path, config: RunConfig) -> str:
    """The run's id: ``run_id`` from run.toml, else the folder name."""
    return config.run_id or run_dir.name


def find_run_dirs(raw: Path) -> list[Path]:
    """Every run folder at or below ``raw`` (a folder that holds a run.toml), sorted."""
    if (raw / RUN_FILE).is_file():
        return [raw]
    return sorted(p.parent for p in raw.rglob(RUN_FILE) if p.is_file())




def data_files(folder: Path) -> list[Path]:
    """The files in a run folder (or a logger's folder) other than its run.toml, in name order."""
    return sorted(p for p in folder.iterdir() if p.is_file() and p.name != RUN_FILE)


def campaign_folder(raw: Path) -> Path:
    """The campaign folder of ``raw``: ``raw`` itself, or its parent when ``raw`` is a run folder."""
    return raw.parent if (raw / RUN_FILE).is_file() else raw


def source_path(run_dir: Path, spec: SourceSpec, source: str) -> Path:
    """The source file's path, which must stay inside the run folder (symlinks resolved)."""
    path = (run_dir / spec.file).resolve()
    if not path.is_relative_to(run_dir.resolve()):
        raise IngestError("file lies outside the run folder; 'file' must name a file inside it",
                          file=spec.file, source=source)
    return path
