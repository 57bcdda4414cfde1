"""run.toml: the metadata of one run and how to read each of its sources (DATA_CONTRACT §1)."""

from __future__ import annotations

import datetime as dt
import tomllib
from pathlib import Path, PurePosixPath, PureWindowsPath
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from fieldtest.core.signals import SOURCES, required_signals, signals_for
from fieldtest.errors import ConfigError
from fieldtest.io.suggest import did_you_mean

RUN_FILE = "run.toml"


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ChannelSpec(_Strict):
    """Where a canonical signal sits in a source file and in which unit."""

    column: str = Field(min_length=1)
    unit: str = Field(min_length=1)


class SourceSpec(_Strict):
    """One acquisition system's file."""

    format: Literal["csv", "parquet", "tdms", "mdf4"]
    file: str = Field(min_length=1)
    time: str | None = None
    start: dt.datetime | None = None
    delimiter: str = Field(",", min_length=1, max_length=1)
    decimal: Literal[".", ","] = "."
    skip_rows: int = Field(0, ge=0)
    encoding: str = "utf-8"
    comment: str | None = Field("#", min_length=1, max_length=1)
    group: str | None = None
    channels: dict[str, ChannelSpec]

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
        return self


class RunConfig(_Strict):
    """A parsed, validated run.toml."""

    run_id: str | None = Field(None, min_length=1, pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
    vehicle: str | None = None
    train_speed_kmh: float | None = Field(None, gt=0, lt=1000)
    leeward_side: Literal["right", "left"]
    description: str = ""
    sources: dict[str, SourceSpec]

    @model_validator(mode="after")
    def _sources_and_signals(self) -> RunConfig:
        for name, spec in self.sources.items():
            if name not in SOURCES:
                raise ValueError(f"unknown source [sources.{name}]. {did_you_mean(name, SOURCES)}")
            allowed = signals_for(name)
            for signal in spec.channels:
                if signal not in allowed:
                    raise ValueError(
                        f"[sources.{name}.channels] has {signal!r}, which is not a {name} signal. "
                        f"{did_you_mean(signal, allowed)}"
                    )
        if "posture" not in self.sources:
            raise ValueError("missing section [sources.posture]: every run needs a posture log")
        return self

    def missing_required(self, source: str) -> list[str]:
        """Required signals of ``source`` that its channel table does not map."""
        return [s for s in required_signals(source) if s not in self.sources[source].channels]


def _format_error(err: dict, model: type[BaseModel]) -> str:
    loc = ".".join(str(p) for p in err["loc"])
    if err["type"] == "extra_forbidden":
        key = str(err["loc"][-1])
        fields = _fields_at(model, err["loc"][:-1])
        return f"unknown key {loc!r}. {did_you_mean(key, fields)}"
    if err["type"] == "missing":
        return f"missing required key {loc!r}"
    msg = err["msg"].removeprefix("Value error, ")
    value = err.get("input")
    shown = "" if isinstance(value, dict) or value is None else f" (got {value!r})"
    return f"{loc}: {msg}{shown}" if loc else msg


def _fields_at(model: type[BaseModel], loc: tuple) -> list[str]:
    """Field names of the model nested at ``loc`` (for 'did you mean' on unknown keys)."""
    current: type[BaseModel] = model
    for part in loc:
        if isinstance(part, int) or current is None:
            continue
        field = current.model_fields.get(str(part))
        if field is None:
            # a dict key such as a source or signal name: step into the dict's value model
            continue
        ann = field.annotation
        args = getattr(ann, "__args__", ())
        nxt = next((a for a in (ann, *args) if isinstance(a, type) and issubclass(a, BaseModel)), None)
        current = nxt or current
    return list(current.model_fields)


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
    try:
        return RunConfig.model_validate(data)
    except ValidationError as exc:
        problems = [_format_error(e, RunConfig) for e in exc.errors()]
        raise ConfigError("; ".join(problems), file=file) from exc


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


