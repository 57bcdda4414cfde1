"""The Python API, for notebooks: process a campaign, then open what it wrote.

>>> import fieldtest
>>> outcomes = fieldtest.process("data/raw/sample", "reports/sample", report={"pdf": False})
>>> campaign = fieldtest.open("reports/sample")
>>> campaign["R03"].fits.loc["D3"]

Everything here is a thin layer over the same runner the ``fieldtest`` command uses, so a
notebook and the command give the same files and the same numbers.
"""

from __future__ import annotations

import builtins
import json
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from functools import cached_property
from os import PathLike
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fieldtest.errors import ConfigError

if TYPE_CHECKING:
    import pandas as pd
    import polars as pl

    from fieldtest.runner.run import RunOutcome

StrPath = str | PathLike[str]

#: ``Run.table(name)`` → the artefact it reads.
TABLES = {
    "ingest:wheelset": "ingest/wheelset.parquet",
    "ingest:posture": "ingest/posture.parquet",
    "sync": "sync/aligned.parquet",
    "filter": "filter/filtered.parquet",
    "spectrum": "spectrum/amplitude.parquet",
    "psd": "spectrum/psd.parquet",
    "fit": "fit/predicted.parquet",
    "predict": "predict/predicted.parquet",
}


def process(raw: StrPath, out: StrPath, *, config: StrPath | None = None, vehicles: tuple[StrPath, ...] = (),
            jobs: int = 1, force: bool = False, **params: Mapping[str, Any]) -> list[RunOutcome]:
    """Process every run folder under ``raw`` into ``out``, as ``fieldtest run`` does.

    Parameters
    ----------
    raw
        A campaign folder (every folder below it with a run.toml is a run) or one run folder.
    out
        The output folder; each run writes ``out/<run_id>/``.
    config
        A campaign configuration file; by default the campaign folder's ``fieldtest.toml``.
    vehicles
        Folders of vehicle files, searched before the campaign's ``vehicles/`` folder.
    jobs
        Runs processed at once.
    force
        Run every stage, even those whose lock record still holds.
    **params
        Stage parameters by section, overriding the configuration:
        ``filter={"cutoff_hz": 1.5}, report={"pdf": False}``.

    Returns
    -------
    One outcome per run (``.ok``, ``.errors``, ``.warnings``); the runs' files are in ``out``.

    Raises
    ------
    ConfigError
        No run folder under ``raw``, an output folder inside it, or an invalid parameter.
    """
    from fieldtest.runner.campaign_runs import process_campaign
    from fieldtest.runner.params import campaign_config_for, load_params

    raw, out = Path(raw), Path(out)
    for section, values in params.items():
        if not isinstance(values, Mapping):
            raise ConfigError(f"parameter section {section!r} must be a dict of keys and values, "
                              f"such as {section}={{'key': value}}")
    chosen = Path(config) if config is not None else campaign_config_for(raw)
    merged, _ = load_params(config=chosen, values=dict(params))
    return process_campaign(raw, out, params=merged, jobs=jobs, force=force,
                            vehicles_dirs=tuple(Path(v) for v in vehicles))


def open(out: StrPath) -> Campaign:  # noqa: A001 - fieldtest.open mirrors the built-in for a results folder
    """Open an output folder that ``fieldtest run`` or :func:`process` wrote.

    Raises
    ------
    ConfigError
        When the folder is missing or holds no run's results.json.
    """
    root = Path(out)
    if not root.is_dir():
        raise ConfigError("is not a folder", file=str(root))
    runs = sorted(p.parent for p in root.glob("*/results.json"))
    if not runs:
        raise ConfigError("holds no results.json of a run; process a campaign into it first", file=str(root))
    return Campaign(root, {r.name: Run(r) for r in runs})


@dataclass(frozen=True)
class Run:
    """One processed run: its results, its stage tables and its report."""

    path: Path

    @property
    def run_id(self) -> str:
        return self.path.name

    @cached_property
    def results(self) -> dict[str, Any]:
        """The run's results.json, parsed (docs/results.md describes every field)."""
        return json.loads((self.path / "results.json").read_text(encoding="utf-8"))

    @property
    def ok(self) -> bool:
        return self.results.get("status") == "ok"

    def table(self, name: str) -> pl.DataFrame:
        """A stage's table as a polars DataFrame (``.to_pandas()`` for pandas).

        ``name`` is ``sync``, ``filter``, ``fit``, ``spectrum`` (amplitude spectra), ``psd``,
        ``predict``, ``ingest:wheelset`` or ``ingest:posture``. Column names carry their units.

        Raises
        ------
        KeyError
            For another name.
        ConfigError
            When the run has no such table (its stage did not run or failed).
        """
        import polars as pl

        if name not in TABLES:
            raise KeyError(f"{name!r} is not a table; the tables are {', '.join(TABLES)}")
        path = self.path / TABLES[name]
        if not path.is_file():
            raise ConfigError(f"has no {name} table (did the stage run?)", file=str(path))
        return pl.read_parquet(path)

    @property
    def fits(self) -> pd.DataFrame:
        """Every fitted model's coefficients: one row per (model, coefficient), with the
        estimate, its standard errors (HAC's, the clock's, and the two together, which the
        95 % interval rests on), the OLS interval, the coefficient's effective n, and the
        model's r², rmse and n."""
        import pandas as pd

        rows = []
        for model, fit in self.results.get("fits", {}).items():
            for name, ci in fit.get("ci95", {}).items():
                ols = fit.get("ci95_ols", {}).get(name, (None, None))
                rows.append({"model": model, "coefficient": name, "estimate": fit.get(name),
                             "se_hac": fit.get("se_hac", {}).get(name),
                             "se_clock": (fit.get("se_clock") or {}).get(name), "se": (fit.get("se") or {}).get(name),
                             "ci95_low": ci[0], "ci95_high": ci[1],
                             "ci95_ols_low": ols[0], "ci95_ols_high": ols[1], "r2": fit.get("r2"),
                             "rmse": fit.get("rmse"), "n": fit.get("n"),
                             "n_eff": (fit.get("n_eff") or {}).get(name)})
        frame = pd.DataFrame(rows, columns=["model", "coefficient", "estimate", "se_hac", "se_clock", "se",
                                            "ci95_low", "ci95_high",
                                            "ci95_ols_low", "ci95_ols_high", "r2", "rmse", "n", "n_eff"])
        return frame.set_index(["model", "coefficient"])

    @property
    def report_path(self) -> Path | None:
        """The run's report.pdf, else its report.html, else None."""
        for name in ("report.pdf", "report.html"):
            if (self.path / name).is_file():
                return self.path / name
        return None

    def __repr__(self) -> str:
        return f"Run({self.run_id!r}, status={self.results.get('status')!r})"


@dataclass(frozen=True)
class Campaign(Mapping[str, Run]):
    """An output folder: its runs by run id, and the campaign's pooled results."""

    path: Path
    runs: dict[str, Run]

    def __getitem__(self, run_id: str) -> Run:
        try:
            return self.runs[run_id]
        except KeyError:
            raise KeyError(f"no run {run_id!r} in {self.path}; the runs are {', '.join(self.runs)}") from None

    def __iter__(self) -> Iterator[str]:
        return iter(self.runs)

    def __len__(self) -> int:
        return len(self.runs)

    @cached_property
    def summary(self) -> dict[str, Any] | None:
        """campaign.json (per-run table, pooled coefficients, agreement), or None."""
        path = self.path / "campaign.json"
        return json.loads(path.read_text(encoding="utf-8")) if path.is_file() else None

    @cached_property
    def coefficients(self) -> dict[str, Any] | None:
        """coefficients.json (the pooled D3 for `fieldtest predict`), or None."""
        path = self.path / "coefficients.json"
        return json.loads(path.read_text(encoding="utf-8")) if path.is_file() else None

    @property
    def fits(self) -> pd.DataFrame:
        """Every run's fits in one table, indexed by (run, model, coefficient)."""
        import pandas as pd

        frames = {run_id: run.fits for run_id, run in self.runs.items() if run.ok}
        if not frames:
            return pd.DataFrame()
        return pd.concat(frames, names=["run"])

    def __repr__(self) -> str:
        return f"Campaign({str(self.path)!r}, runs={builtins.list(self.runs)})"
