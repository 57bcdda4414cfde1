"""The command line: exit codes, messages, --json, and raw data left untouched."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner
from synth import write_simple_run

from fieldtest.cli.main import cli


@pytest.fixture
def campaign(tmp_path):
    raw = tmp_path / "raw"
    write_simple_run(raw / "R01", "csv", duration_s=3.0)
    write_simple_run(raw / "R02", "parquet", duration_s=3.0)
    (raw / "R02" / "posture.parquet").write_bytes(b"PAR1 this is not parquet PAR1")
    return raw


def test_one_broken_run_does_not_stop_the_good_one(campaign, tmp_path, hashes):
    before = hashes(campaign)
    out = tmp_path / "out"
    result = CliRunner().invoke(cli, ["run", str(campaign), "--out", str(out)])
    assert result.exit_code == 1, result.output
    good = json.loads((out / "R01" / "results.json").read_text())
    bad = json.loads((out / "R02" / "results.json").read_text())
    assert good["status"] == "ok" and good["errors"] == []
    assert bad["status"] == "failed"
    assert bad["errors"][0]["stage"] == "ingest"
    assert "posture.parquet" in bad["errors"][0]["message"]
    assert "is not a readable Parquet file" in bad["errors"][0]["message"]
    assert "R02" in result.output and "FAILED" in result.output
    assert "Traceback" not in result.output
    assert hashes(campaign) == before


def test_all_good_exits_0_and_results_follow_the_contract(tmp_path, hashes):
    raw = tmp_path / "raw"
    write_simple_run(raw / "R01", "tdms", duration_s=3.0)
    before = hashes(raw)
    result = CliRunner().invoke(cli, ["run", str(raw), "--out", str(tmp_path / "out"), "--json"])
    assert result.exit_code == 0, result.output
    outcome = json.loads(result.output)
    assert [o["status"] for o in outcome] == ["ok"]
    results = json.loads((tmp_path / "out" / "R01" / "results.json").read_text())
    assert results["schema"] == "fieldtest.results/1"
    assert list(results)[:5] == ["schema", "run_id", "status", "errors", "warnings"]
    for key in ("sync", "spectra", "fits", "analytic", "peaks", "safety", "provenance"):
        assert key in results
    prov = results["provenance"]
    assert prov["fieldtest_version"] == "0.1.0"
    assert set(prov["inputs"]) == {"wheelset.tdms", "posture.tdms"}
    assert all(v.startswith("sha256:") and len(v) == 71 for v in prov["inputs"].values())
    assert hashes(raw) == before


def test_single_run_folder_and_ingest_alone(tmp_path):
    run = write_simple_run(tmp_path / "raw" / "R07", "csv", duration_s=2.0)
    result = CliRunner().invoke(cli, ["ingest", str(run), "-o", str(tmp_path / "out")])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "out" / "R07" / "ingest" / "posture.parquet").is_file()


def test_usage_errors_exit_2(tmp_path):
    runner = CliRunner()
    assert runner.invoke(cli, ["run", str(tmp_path / "nope"), "--out", str(tmp_path / "o")]).exit_code == 2
    empty = tmp_path / "empty"
    empty.mkdir()
    result = runner.invoke(cli, ["run", str(empty), "--out", str(tmp_path / "o")])
    assert result.exit_code == 2
    assert "holds no run folder" in result.output


def test_out_inside_raw_is_refused(tmp_path, hashes):
    raw = tmp_path / "raw"
    write_simple_run(raw / "R01", "csv", duration_s=2.0)
    before = hashes(raw)
    result = CliRunner().invoke(cli, ["run", str(raw), "--out", str(raw / "out")])
    assert result.exit_code == 2
    assert "lies inside the raw folder" in result.output
    assert hashes(raw) == before


def test_help_has_an_example_and_version():
    runner = CliRunner()
    for command in ([], ["run"], ["ingest"]):
        result = runner.invoke(cli, [*command, "-h"])
        assert result.exit_code == 0
        assert "Example" in result.output
    result = runner.invoke(cli, ["--version"])
    assert result.exit_code == 0 and "0.1.0" in result.output


def test_duplicate_run_ids_do_not_overwrite(tmp_path):
    raw = tmp_path / "raw"
    write_simple_run(raw / "A" / "R01", "csv", duration_s=2.0)
    write_simple_run(raw / "B" / "R01", "csv", duration_s=2.0)
    result = CliRunner().invoke(cli, ["run", str(raw), "--out", str(tmp_path / "out")])
    assert result.exit_code == 1
    assert "run_id 'R01' is already used by" in result.output


def test_help_and_version_import_nothing_heavy():
    import subprocess
    import sys

    for args in (["--help"], ["--version"], ["run", "--help"]):
        proc = subprocess.run([sys.executable, "-X", "importtime", "-m", "fieldtest.cli", *args],
                              capture_output=True, text=True, check=True)
        imported = {line.split("|")[-1].strip() for line in proc.stderr.splitlines() if "|" in line}
        heavy = {m for m in imported if m.split(".")[0] in
                 ("numpy", "scipy", "matplotlib", "polars", "pyarrow", "pandas", "statsmodels", "typst",
                  "nptdms", "asammdf", "pint", "jinja2", "rich", "pydantic")}
        assert heavy == set(), (args, sorted(heavy)[:5])


def test_a_command_that_reads_no_raw_file_loads_neither_the_readers_nor_pydantic(tmp_path):
    """Every command runs inside the handler that keeps library log lines off stderr; the handler
    itself loads nothing (it used to load the readers, and with them pydantic: a third to half
    a second on every command)."""
    import subprocess
    import sys

    raw, out = tmp_path / "raw", tmp_path / "out"
    write_simple_run(raw / "R01", "csv", duration_s=3.0)
    assert CliRunner().invoke(cli, ["run", str(raw), "--out", str(out), "--set", "report.pdf=false"]).exit_code == 0
    proc = subprocess.run([sys.executable, "-X", "importtime", "-m", "fieldtest", "verify", str(out)],
                          capture_output=True, text=True, check=True)
    assert "every artefact matches" in proc.stdout
    imported = {line.split("|")[-1].strip() for line in proc.stderr.splitlines() if "|" in line}
    assert not {m for m in imported if m.split(".")[0] == "pydantic" or m.startswith("fieldtest.io.readers")}


def test_json_usage_errors_are_json(tmp_path):
    from fieldtest.cli.main import cli as group

    result = CliRunner().invoke(group, ["run", str(tmp_path / "missing"), "--out", str(tmp_path / "o"), "--json"])
    assert result.exit_code == 2
    doc = json.loads(result.output)
    assert doc["kind"] == "usage" and "does not exist" in doc["error"] and doc["exit_code"] == 2
    (tmp_path / "empty").mkdir()
    result = CliRunner().invoke(group, ["run", str(tmp_path / "empty"), "--out", str(tmp_path / "o"), "--json"])
    doc = json.loads(result.output)
    assert result.exit_code == 2 and "holds no run folder" in doc["error"]


@pytest.mark.parametrize("command", ["schema", "status"])
def test_output_into_a_pipe_whose_reader_has_gone_ends_quietly_with_141(tmp_path, command):
    """`fieldtest status ... | head` : the reader leaves, the command stops without an error
    message or a traceback, and exits 141 (128 + SIGPIPE), told apart from a failed run (1).
    ``schema`` has no error handler of its own, ``status`` has one (which used to turn the
    broken pipe into ``Error: BrokenPipeError``)."""
    import os
    import subprocess
    import sys

    if command == "status":
        raw, out = tmp_path / "raw", tmp_path / "out"
        write_simple_run(raw / "R01", "csv", duration_s=3.0)
        args = ["status", str(raw), "--out", str(out)]
    else:
        args = ["schema", "run-toml"]
    read, write = os.pipe()
    os.close(read)  # the reader is gone before the command writes its first line
    try:
        proc = subprocess.run([sys.executable, "-m", "fieldtest", *args], stdout=write, stderr=subprocess.PIPE,
                              text=True, timeout=120)
    finally:
        os.close(write)
    assert proc.returncode == 141, proc.stderr
    assert proc.stderr == ""


def test_an_unexpected_error_is_one_line_and_its_traceback_comes_with_verbose(tmp_path, monkeypatch):
    """No traceback without --verbose, even for a bug: any error that is not fieldtest's own
    becomes one line that says what it is and how to see more."""
    import fieldtest.runner.lock as lock

    raw, out = tmp_path / "raw", tmp_path / "out"
    write_simple_run(raw / "R01", "csv", duration_s=3.0)
    assert CliRunner().invoke(cli, ["run", str(raw), "--out", str(out), "--set", "report.pdf=false"]).exit_code == 0

    def broken(root):
        raise RuntimeError("a bug")

    monkeypatch.setattr(lock, "verify", broken)
    result = CliRunner().invoke(cli, ["verify", str(out)])
    assert result.exit_code == 1
    assert result.output == ("Error: internal error (RuntimeError: a bug); run the command again with --verbose for "
                             "the traceback, and report it\n")
    result = CliRunner().invoke(cli, ["verify", str(out), "--verbose"])
    assert result.exit_code == 1
    assert "Traceback (most recent call last)" in result.stderr and 'raise RuntimeError("a bug")' in result.stderr
