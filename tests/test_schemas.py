"""The JSON Schemas in docs/schemas are the ones the models give, and real outputs validate against them."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from fieldtest.cli.info import _NAMES
from fieldtest.cli.main import cli
from fieldtest.io.schemas import SCHEMA_NAMES, Coefficients, Results, json_schema

DOCS = Path(__file__).parent.parent / "docs" / "schemas"


@pytest.mark.parametrize("name", SCHEMA_NAMES)
def test_committed_schema_matches_the_model(name):
    committed = json.loads((DOCS / f"{name}.schema.json").read_text(encoding="utf-8"))
    assert committed == json_schema(name), f"regenerate: fieldtest schema {name} > docs/schemas/{name}.schema.json"


def test_schema_command_prints_it():
    assert _NAMES == SCHEMA_NAMES
    result = CliRunner().invoke(cli, ["schema", "results"])
    assert result.exit_code == 0
    assert json.loads(result.output)["properties"]["schema"]["const"] == "fieldtest.results/1"


def test_real_outputs_validate(sim_campaign):
    out, _, _ = sim_campaign
    for path in sorted(out.glob("*/results.json")):
        Results.model_validate(json.loads(path.read_text()))
    Coefficients.model_validate(json.loads((out / "coefficients.json").read_text()))


def test_a_failed_run_validates(tmp_path):
    from fieldtest.runner.run import process_run

    run = tmp_path / "R"
    run.mkdir()
    (run / "run.toml").write_text('leeward_side = "up"\n')
    outcome = process_run(run, tmp_path / "out")
    assert not outcome.ok
    doc = Results.model_validate(json.loads((tmp_path / "out" / "R" / "results.json").read_text()))
    assert doc.status == "failed" and doc.errors[0].stage == "config"


def test_docs_results_md_describes_every_field():
    from fieldtest.io import schemas

    text = (Path(__file__).parent.parent / "docs" / "results.md").read_text(encoding="utf-8")
    models = [m for m in vars(schemas).values() if isinstance(m, type) and issubclass(m, schemas._Doc)
              and m is not schemas._Doc]
    missing = [f"{m.__name__}.{f.alias or n}" for m in models for n, f in m.model_fields.items()
               if f"| `{f.alias or n}` |" not in text]
    assert not missing, missing


def test_results_name_the_installed_library_versions_each_in_a_dict_of_its_own():
    from importlib import metadata

    from fieldtest.io.results import build_results

    first = build_results("R", errors=[], summaries={})["provenance"]["libraries"]
    assert first["numpy"] == metadata.version("numpy") and first["pyarrow"] == metadata.version("pyarrow")
    first["numpy"] = "changed"  # the versions are looked up once per process: no caller's edit reaches the next
    assert build_results("R", errors=[], summaries={})["provenance"]["libraries"]["numpy"] == metadata.version("numpy")
