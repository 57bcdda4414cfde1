"""Stage parameters: the pipeline definition's defaults, a campaign's overrides, the command line's.

Precedence, lowest first: the code defaults of :class:`fieldtest.stages.params.Params`, then
the pipeline definition that ships in the package (``fieldtest/data/params.toml``), then the
campaign's configuration (``--config FILE``, else ``fieldtest.toml`` in the campaign folder),
then ``--set section.key=value``. The merged result is validated; an unknown section or key
gets a "did you mean". Nothing is looked up by a folder's name.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fieldtest.data import data_path
from fieldtest.errors import ConfigError
from fieldtest.io.runconfig import campaign_folder, read_toml
from fieldtest.io.validation import validated
from fieldtest.stages.params import Params

if TYPE_CHECKING:
    from pydantic import ValidationError

PIPELINE_FILE = data_path("params.toml")
#: The campaign configuration file a campaign folder may hold.
CAMPAIGN_FILE = "fieldtest.toml"


def _load(path: Path) -> dict:
    data = read_toml(path)
    return data.get("params", data)


def _merge(base: dict, extra: dict) -> dict:
    out = dict(base)
    for key, value in extra.items():
        out[key] = _merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def parse_override(text: str) -> dict:
    """``filter.cutoff_hz=1.5`` → ``{"filter": {"cutoff_hz": 1.5}}``; the value is read as TOML."""
    if "=" not in text or "." not in text.split("=", 1)[0]:
        raise ConfigError(f"--set {text!r} is not SECTION.KEY=VALUE (for example filter.cutoff_hz=1.5)")
    key, raw = text.split("=", 1)
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw  # a bare word is a string
    out: dict[str, Any] = {}
    node = out
    parts = key.strip().split(".")
    for part in parts[:-1]:
        node = node.setdefault(part, {})
    node[parts[-1]] = value
    return out


def campaign_config_for(raw: Path) -> Path | None:
    """The campaign folder's ``fieldtest.toml``, when it has one."""
    path = campaign_folder(raw) / CAMPAIGN_FILE
    return path if path.is_file() else None


def load_params(*, pipeline_file: Path | None = PIPELINE_FILE, config: Path | None = None,
                values: dict | None = None, overrides: tuple[str, ...] = ()) -> tuple[Params, list[str]]:
    """Merge and validate the parameters; returns them and the files they came from.

    Raises
    ------
    ConfigError
        A file is unreadable or a value or key is invalid (with its path and a hint).
    """
    layers: list[tuple[str, dict]] = []  # (where from, its values), lowest precedence first
    for path in (pipeline_file, config):
        if path is not None and path.is_file():
            layers.append((str(path), _load(path)))
        elif path is not None and path is config:
            raise ConfigError("campaign configuration not found", file=str(path))
    if values:  # from the Python API: {section: {key: value}}
        layers.append(("keyword arguments", values))
    layers += [(f"--set {text}", parse_override(text)) for text in overrides]
    merged: dict = {}
    for _, layer in layers:
        merged = _merge(merged, layer)
    sources = [label for label, _ in layers]
    return validated(Params, merged, file=", ".join(sources) or "parameters",
                     where=lambda exc: _setters(layers, exc)), sources


def _setters(layers: list[tuple[str, dict]], exc: ValidationError) -> str:
    """Where the keys that ``exc`` names were set: for each, the last layer that sets it (the one that counts)."""
    found = []
    for err in exc.errors():
        for label, layer in reversed(layers):
            node: Any = layer
            for part in err["loc"]:
                node = node.get(part, _UNSET) if isinstance(node, dict) else _UNSET
            if err["loc"] and node is not _UNSET:
                found.append(label)
                break
    return ", ".join(dict.fromkeys(found))


_UNSET = object()
