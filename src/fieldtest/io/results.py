"""results.json: the schema `fieldtest.results/1` that dashboards and scheduled jobs read."""

from __future__ import annotations

import functools
from importlib import metadata
from typing import Any

from fieldtest import __version__

SCHEMA = "fieldtest.results/1"

#: Keys of results.json that stages fill, in the order the contract lists them.
STAGE_KEYS = ("sync", "spectra", "fits", "analytic", "peaks", "safety")
#: Keys only some pipelines fill (``fieldtest predict``); absent unless a stage wrote them.
OPTIONAL_KEYS = ("prediction", "sync_effect")
_EMPTY: dict[str, Any] = {"sync": None, "spectra": {}, "fits": {}, "analytic": None, "peaks": [], "safety": None}

_LIBRARIES = ("numpy", "scipy", "polars", "pyarrow", "statsmodels", "pint", "pydantic", "nptdms", "asammdf")


def library_versions() -> dict[str, str]:
    """Versions of the libraries whose numbers end up in the results (the caller's own dict)."""
    return dict(_versions())


@functools.lru_cache(maxsize=1)
def _versions() -> dict[str, str]:
    # looked up once per process: each lookup reads a package's metadata from disk (8.5 ms for the
    # nine, twice per run)
    out = {}
    for name in _LIBRARIES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return out


def build_results(
    run_id: str,
    *,
    errors: list[dict[str, str]],
    summaries: dict[str, dict[str, Any]],
) -> dict[str, Any]:
    """Compose results.json from the stage summaries found in the run's store.

    Parameters
    ----------
    run_id
        The run's id.
    errors
        ``{"stage": ..., "message": ...}`` for each failure; any error makes the run failed.
    summaries
        Stage name → the summary that stage wrote (its results, warnings, inputs, params).
    """
    results: dict[str, Any] = {
        "schema": SCHEMA,
        "run_id": run_id,
        "status": "failed" if errors else "ok",
        "errors": list(errors),
        "warnings": [],
        "notes": [],
        **{k: (v.copy() if isinstance(v, dict | list) else v) for k, v in _EMPTY.items()},
    }
    inputs: dict[str, str] = {}
    params: dict[str, Any] = {}
    stages: dict[str, int] = {}
    for name, summary in summaries.items():
        results["warnings"].extend(summary.get("warnings", []))
        results["notes"].extend(summary.get("notes", []))
        for key in STAGE_KEYS + OPTIONAL_KEYS:
            if key in summary.get("results", {}):
                results[key] = summary["results"][key]
        inputs.update(summary.get("inputs", {}))
        params[name] = summary.get("params", {})
        stages[name] = summary.get("version")
    results["provenance"] = {
        "fieldtest_version": __version__,
        "inputs": inputs,
        "params": params,
        "stages": stages,
        "libraries": library_versions(),
    }
    return results
