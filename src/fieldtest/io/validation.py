"""pydantic's validation errors as the text of a ConfigError: each problem with its key, what is
wrong and what was given, and for an unknown key the closest names (run.toml, vehicle files,
scenario and batch files, parameters)."""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

from pydantic import BaseModel, ValidationError

from fieldtest.errors import ConfigError
from fieldtest.io.suggest import did_you_mean

Model = TypeVar("Model", bound=BaseModel)


def validated(model: type[Model], data: dict, *, file: str | None = None, prefix: str = "",
              where: Callable[[ValidationError], str] | None = None) -> Model:
    """``model`` validated from ``data``, or a ConfigError that names ``file`` and, after
    ``prefix``, every problem (:func:`problems`). For data merged from several places,
    ``where(exc)`` names those that set the keys in error (``file`` when it names none)."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(prefix + problems(exc, model), file=(where and where(exc)) or file) from exc


def problems(exc: ValidationError, model: type[BaseModel]) -> str:
    """Every problem of ``exc``, raised validating ``model``, in one line."""
    return "; ".join(_problem(e, model) for e in exc.errors())


def _problem(err: dict, model: type[BaseModel]) -> str:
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
