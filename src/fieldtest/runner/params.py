"""Stage parameters: the pipeline definition's defaults, a campaign's overrides, the command line's.

Precedence, lowest first: the code defaults of :class:`fieldtest.stages.params.Params`, then
``pipeline/params.toml`` (the pipeline definition), then ``configs/campaigns/<name>.toml``
(or ``--config FILE``), then ``--set section.key=value``. The merged result is validated;
an unknown section or key gets a "did you mean".
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from fieldtest.errors import ConfigError
from fieldtest.io.runconfig import _format_error, read_toml
from fieldtest.stages.params import Params

REPO = Path(__file__).resolve().parents[3]
PIPELINE_FILE = REPO / "pipeline" / "params.toml"
CAMPAIGNS_DIR = REPO / "configs" / "campaigns"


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
    """``configs/campaigns/<campaign folder name>.toml``, when it exists."""
    path = CAMPAIGNS_DIR / f"{raw.resolve().name}.toml"
    return path if path.is_file() else None


def load_params(*, pipeline_file: Path | None = PIPELINE_FILE, config: Path | None = None,
                overrides: tuple[str, ...] = ()) -> tuple[Params, list[str]]:
    """Merge and validate the parameters; returns them and the files they came from.

    Raises
    ------
    ConfigError
        A file is unreadable or a value or key is invalid (with its path and a hint).
    """
    merged: dict = {}
    sources = []
    for path in (pipeline_file, config):
        if path is not None and path.is_file():
            merged = _merge(merged, _load(path))
            sources.append(str(path))
        elif path is not None and path is config:
            raise ConfigError("campaign configuration not found", file=str(path))
    for text in overrides:
        merged = _merge(merged, parse_override(text))
        sources.append(f"--set {text}")
    try:
        return Params.model_validate(merged), sources
    except ValidationError as exc:
        where = ", ".join(sources) or "parameters"
        raise ConfigError("; ".join(_format_error(e, Params) for e in exc.errors()), file=where) from exc
