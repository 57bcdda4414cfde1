"""Vehicles and campaign configuration are found where the campaign is, in a documented order."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner
from synth import write_simple_run

from fieldtest.cli.main import cli
from fieldtest.io.vehicles import DEFAULT_DIR, ENV_VAR, resolve_vehicle, search_path
from fieldtest.runner.campaign_runs import process_campaign


def _vehicle_copy(folder, name, C_hint):
    folder.mkdir(parents=True, exist_ok=True)
    text = (DEFAULT_DIR / "crh2-paper.toml").read_text()
    (folder / f"{name}.toml").write_text(text.replace('name = "CRH2 trailer (paper parameter set)"',
                                                      f'name = "{C_hint}"'))
    return folder / f"{name}.toml"


def test_search_order_flag_then_campaign_then_env_then_packaged(tmp_path, monkeypatch):
    flag = _vehicle_copy(tmp_path / "flag", "crh380a", "from --vehicles").parent
    camp = tmp_path / "camp"
    _vehicle_copy(camp / "vehicles", "crh380a", "from the campaign")
    env = _vehicle_copy(tmp_path / "env", "crh380a", "from the environment").parent
    monkeypatch.setenv(ENV_VAR, str(env))
    assert resolve_vehicle("crh380a", search=search_path((flag,), campaign=camp)).parent == flag
    assert resolve_vehicle("crh380a", search=search_path((), campaign=camp)).parent == camp / "vehicles"
    assert resolve_vehicle("crh380a", search=search_path(())).parent == env
    monkeypatch.delenv(ENV_VAR)
    assert resolve_vehicle("crh380a", search=search_path(())) == DEFAULT_DIR / "crh380a.toml"


def test_a_vehicle_named_but_not_found_fails_the_run_with_the_names_known(tmp_path):
    raw = tmp_path / "raw"
    run = write_simple_run(raw / "R1", duration_s=10.0)
    text = (run / "run.toml").read_text()
    (run / "run.toml").write_text(text.replace('vehicle = "crh2-paper"', 'vehicle = "crh2-papr"'))
    (outcome,) = process_campaign(raw, tmp_path / "out", campaign=False)
    assert not outcome.ok
    message = outcome.errors[0]["message"]
    assert "vehicle 'crh2-papr' is not in" in message and "Did you mean 'crh2-paper'?" in message
    assert outcome.errors[0]["stage"] == "config"


def test_a_run_without_a_vehicle_gets_one_note_and_no_analytic(tmp_path):
    raw = tmp_path / "raw"
    run = write_simple_run(raw / "R1", duration_s=20.0)
    text = (run / "run.toml").read_text()
    (run / "run.toml").write_text(text.replace('vehicle = "crh2-paper"\n', ""))
    from fieldtest.stages.params import Params, ReportParams

    (outcome,) = process_campaign(raw, tmp_path / "out", campaign=False, params=Params(report=ReportParams(pdf=False)))
    assert outcome.ok, outcome.errors
    res = json.loads((tmp_path / "out" / "R1" / "results.json").read_text())
    assert res["analytic"] is None
    assert [n for n in res["notes"] if "vehicle" in n] == [
        "run.toml names no vehicle: the comparison with analytic coefficients is skipped"]
    assert not any("names no vehicle" in w or "resolved" in w for w in res["warnings"])


def test_campaign_config_is_the_campaign_folders_fieldtest_toml_never_a_name(tmp_path):
    raw = tmp_path / "sample"  # the bundled sample's name: its settings must not be picked up
    write_simple_run(raw / "R1", duration_s=20.0)
    out = tmp_path / "out"
    result = CliRunner().invoke(cli, ["status", str(raw), "--out", str(out), "--json"])
    assert result.exit_code == 0, result.output
    from fieldtest.runner.params import campaign_config_for

    assert campaign_config_for(raw) is None
    (raw / "fieldtest.toml").write_text("[fit]\nmin_duration_s = 0.25\n")
    assert campaign_config_for(raw) == raw / "fieldtest.toml"
    assert campaign_config_for(raw / "R1") == raw / "fieldtest.toml"  # a run folder: its campaign's
    result = CliRunner().invoke(cli, ["run", str(raw), "--out", str(out), "--set", "report.pdf=false"])
    assert result.exit_code == 0, result.output
    summary = json.loads((out / "R1" / "fit" / "summary.json").read_text())
    assert summary["params"]["min_duration_s"] == 0.25


def test_coefficients_takes_a_name_or_a_file(tmp_path):
    by_name = CliRunner().invoke(cli, ["coefficients", "crh2-paper", "--json"])
    by_file = CliRunner().invoke(cli, ["coefficients", str(DEFAULT_DIR / "crh2-paper.toml"), "--json"])
    assert by_name.exit_code == 0 and by_file.exit_code == 0, by_name.output
    a, b = json.loads(by_name.output), json.loads(by_file.output)
    assert a["C_per_deg"] == b["C_per_deg"] == pytest.approx(0.1694, rel=0.01)
    missing = CliRunner().invoke(cli, ["coefficients", "crh38Oa"])
    assert missing.exit_code == 1 and "Did you mean 'crh380a'" in missing.output
