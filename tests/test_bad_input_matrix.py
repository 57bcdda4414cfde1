"""Every bad input of the hardening matrix, in one campaign with two good runs.

Each case has its documented outcome (docs/hardening.md): a clear error and status failed,
or a warning and the run goes on. The batch finishes, the good runs are ok, every failed run
has a one-line reason, no traceback is printed, and the raw folder is byte-identical after.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner
from synth import P_STATIC_N, simple_sources, write_simple_run

from fieldtest.cli.main import cli
from fieldtest.io.writers import write_run

DUR = 30.0


def _lines(run, name="posture.csv"):
    return (run / name).read_text().splitlines()


def _put(run, lines, name="posture.csv"):
    (run / name).write_text("\n".join(lines) + "\n")


def _edit(run, old, new):
    text = (run / "run.toml").read_text()
    assert old in text, old
    (run / "run.toml").write_text(text.replace(old, new, 1))


def _with(raw, run_id, mutate_sources=None, fmt="csv", **kw):
    sources = simple_sources(duration_s=DUR, **kw)
    if mutate_sources:
        mutate_sources(sources)
    return write_run(raw / run_id, sources, fmt=fmt, run_id=run_id, vehicle="crh2-paper")


def build(raw):
    write_simple_run(raw / "GOOD1", "csv", duration_s=DUR, seed=1)
    write_simple_run(raw / "GOOD2", "parquet", duration_s=DUR, seed=2)

    r = write_simple_run(raw / "TRUNC", "csv", duration_s=DUR)
    data = (r / "posture.csv").read_bytes()
    (r / "posture.csv").write_bytes(data[: data.rfind(b",", 0, len(data) // 2) + 1])

    r = write_simple_run(raw / "BADPQ", "parquet", duration_s=DUR)
    data = (r / "posture.parquet").read_bytes()
    (r / "posture.parquet").write_bytes(data[: len(data) // 2])

    r = write_simple_run(raw / "BADTDMS", "tdms", duration_s=DUR)
    (r / "wheelset.tdms").write_bytes(b"TDSm" + bytes(200))

    r = write_simple_run(raw / "BADMDF", "mdf4", duration_s=DUR)
    (r / "posture.mf4").write_bytes(b"MDF     4.10    " + np.random.default_rng(0).bytes(500))

    r = write_simple_run(raw / "BINCSV", "csv", duration_s=DUR)
    (r / "wheelset.csv").write_bytes(np.random.default_rng(1).bytes(4000))

    r = write_simple_run(raw / "DUPT", "csv", duration_s=DUR)
    lines = _lines(r)
    lines.insert(101, lines[100])
    _put(r, lines)

    r = write_simple_run(raw / "BACK", "csv", duration_s=DUR)
    lines = _lines(r)
    lines[300], lines[301] = lines[301], lines[300]
    _put(r, lines)

    r = write_simple_run(raw / "RESET", "csv", duration_s=DUR)
    lines = _lines(r)
    head, body = lines[0], lines[1:]
    restarted = [",".join([f"{float(row.split(',')[0]) - 15.0 if i >= len(body) // 2 else float(row.split(',')[0]):.9f}",
                           *row.split(",")[1:]]) for i, row in enumerate(body)]
    _put(r, [head, *restarted])

    def nan_burst(s):
        s["posture"].signals["roll"][2000:2100] = np.nan
    _with(raw, "NANS", nan_burst)

    def dead(s):
        s["posture"].signals["roll"] = np.full_like(s["posture"].signals["roll"], 0.25)
    _with(raw, "DEAD", dead)

    def clipped(s):
        s["wheelset"].signals["P_right"] = np.minimum(s["wheelset"].signals["P_right"], P_STATIC_N * 1.2)
    _with(raw, "CLIP", clipped)

    def unloaded(s):
        for side in ("P_left", "P_right"):
            s["wheelset"].signals[side][1000:1200] = 1.0
    _with(raw, "UNLOAD", unloaded)

    write_simple_run(raw / "RATE", "csv", duration_s=DUR, rate_hz=200.0)

    r = write_simple_run(raw / "NOOVER", "csv", duration_s=DUR)
    _edit(r, "[sources.posture]\nformat", "[sources.posture]\nformat")
    text = (r / "run.toml").read_text()
    head, post = text.split("[sources.posture]", 1)
    (r / "run.toml").write_text(head + "[sources.posture]" + post.replace("2016-05-12 14:03", "2016-05-12 15:03", 1))

    r = write_simple_run(raw / "UNITS", "csv", duration_s=DUR)
    _edit(r, 'column = "lateral_mm"\nunit = "mm"', 'column = "lateral_mm"\nunit = "m"')

    r = write_simple_run(raw / "TYPES", "csv", duration_s=DUR)
    _edit(r, 'leeward_side = "right"', 'leeward_side = "right"\ntrain_speed_kmh = "fast"')

    r = write_simple_run(raw / "KEYS", "csv", duration_s=DUR)
    _edit(r, 'leeward_side = "right"', 'leeward_side = "right"\nvehicel = "x"')

    r = write_simple_run(raw / "NOSECT", "csv", duration_s=DUR)
    text = (r / "run.toml").read_text()
    (r / "run.toml").write_text(text[: text.index("[sources.posture]")])


FAILED = {
    "TRUNC": "ends in the middle of a line",
    "BADPQ": "is not a readable Parquet file",
    "BADTDMS": "is not a readable TDMS file",
    "BADMDF": "is not a readable MDF4 file",
    "BINCSV": "is not a text file",
    "DUPT": "time is not monotonic: it repeats",
    "BACK": "time is not monotonic: it goes backwards",
    "RESET": "The clock seems to have reset",
    "DEAD": "regressor roll_deg is constant",
    "NOOVER": "do not overlap",
    "TYPES": "train_speed_kmh",
    "KEYS": "unknown key 'vehicel'. Did you mean 'vehicle'?",
    "NOSECT": "missing section [sources.posture]",
    "UNITS": "implausible for a declared unit of 'm'",
}
WARNED = {
    "NANS": "are not finite",
    "CLIP": "clipped (saturated)",
    "UNLOAD": "D is undefined there",
    "RATE": "measured sample rate 200.00 Hz",
}


@pytest.fixture(scope="module")
def matrix(tmp_path_factory):
    from conftest import tree_hashes

    root = tmp_path_factory.mktemp("matrix")
    raw = root / "raw"
    build(raw)
    before = tree_hashes(raw)
    result = CliRunner().invoke(cli, ["run", str(raw), "--out", str(root / "out"), "--set", "report.pdf=false"])
    return raw, root / "out", result, before


def test_batch_finishes_good_runs_ok_and_no_traceback(matrix):
    raw, out, result, _ = matrix
    assert result.exit_code == 1
    assert "Traceback" not in result.output
    for good in ("GOOD1", "GOOD2", *WARNED):
        assert json.loads((out / good / "results.json").read_text())["status"] == "ok", good


@pytest.mark.parametrize("run_id", sorted(FAILED))
def test_each_error_case_fails_with_a_one_line_reason(matrix, run_id):
    _, out, result, _ = matrix
    res = json.loads((out / run_id / "results.json").read_text())
    assert res["status"] == "failed"
    message = res["errors"][0]["message"]
    assert FAILED[run_id] in message
    assert "\n" not in message
    line = next(l for l in result.output.splitlines() if l.startswith(run_id + " "))
    assert "FAILED" in line and FAILED[run_id] in line


@pytest.mark.parametrize("run_id", sorted(WARNED))
def test_each_warning_case_goes_on_with_a_warning(matrix, run_id):
    _, out, _, _ = matrix
    res = json.loads((out / run_id / "results.json").read_text())
    assert res["status"] == "ok"
    assert any(WARNED[run_id] in w for w in res["warnings"]), res["warnings"]


def test_raw_folder_is_byte_identical_after_everything(matrix):
    from conftest import tree_hashes

    raw, _, _, before = matrix
    assert tree_hashes(raw) == before
