"""Reports: sections and key numbers, self-contained, escaped, a real PDF, deterministic."""

from __future__ import annotations

import json
import re
from html import unescape
from html.parser import HTMLParser

import pytest
from click.testing import CliRunner

from fieldtest.cli.main import cli
from fieldtest.report.document import num as _num

SECTIONS = ["summary", "quality", "histories", "spectra", "fit", "peaks", "analytic", "safety", "provenance"]


class _Collector(HTMLParser):
    def __init__(self):
        super().__init__()
        self.ids, self.refs, self.tags, self.text = [], [], [], []

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        for name, value in attrs:
            if name == "id":
                self.ids.append(value)
            if name in ("src", "href", "xlink:href") and value is not None:
                self.refs.append(value)

    def handle_data(self, data):
        self.text.append(data)


def _parse(html: str) -> _Collector:
    c = _Collector()
    c.feed(html)
    return c


@pytest.fixture(scope="module")
def run_report(sim_campaign):
    out, _, results = sim_campaign
    return out, results["PULSE"], (out / "PULSE" / "report.html").read_text()


def test_run_report_has_every_section_and_the_key_numbers(run_report):
    _, results, html = run_report
    page = _parse(html)
    assert [i for i in page.ids if i in SECTIONS] == SECTIONS
    text = " ".join(page.text)
    d3 = results["fits"]["D3"]
    for key in ("C_per_deg", "E_per_m", "j"):
        assert _num(d3[key], 5) in text, key
    assert _num(results["spectra"]["roll"]["dominant_hz"], 4) in text
    assert _num(results["sync"]["offset_s"], 7) in text
    assert text.count("<svg") == 0  # figures inline: SVG as markup, the dense scatter as an embedded PNG
    assert html.count("<svg") >= 5 and html.count('src="data:image/png;base64,') == 1


def test_the_spectra_table_gives_each_dominant_frequencys_uncertainty_width_and_flag(run_report):
    _, results, html = run_report
    section = html[html.index('id="spectra"'):html.index('id="fit"')]
    for header in ("± 95 % (Hz)", "half-power width (Hz)", "damping ζ", "peak"):
        assert f"<th>{header}</th>" in section, header
    for name, s in results["spectra"].items():
        row = re.search(rf"<tr><td>{re.escape(name)}</td>(.*?)</tr>", section, re.S).group(1)
        cells = [unescape(c) for c in re.findall(r"<td[^>]*>(.*?)</td>", row, re.S)]
        flag = "at the band's edge" if s["at_band_edge"] else ("clear" if s["clear_peak"] else "no clear peak")
        assert cells[:6] == [_num(s["dominant_hz"], 4), _num(s["uncertainty_hz"], 2),
                             _num(s["half_power_width_hz"], 3), _num(s["damping_ratio"], 2),
                             _num(s["amplitude"], 3), flag], name


def test_the_quality_table_gives_each_sources_measured_rate(run_report):
    """The simulator logs at 260 Hz exactly (with gaps, which the rate leaves out): 260 Hz, and a deviation
    of zero, never a "-0.000 %" from the last bits of a float."""
    out, _, html = run_report
    section = html[html.index('id="quality"'):html.index('id="histories"')]
    for source in ("wheelset", "posture"):
        row = re.search(rf"<tr><td>{source}</td>(.*?)</tr>", section, re.S).group(1)
        cells = [unescape(c) for c in re.findall(r"<td[^>]*>(.*?)</td>", row, re.S)]
        assert cells[2:4] == ["260", "+0.000 %"], (source, cells)


def test_reports_are_self_contained(sim_campaign):
    out = sim_campaign[0]
    for path in [out / "campaign.html", *out.glob("*/report.html")]:
        page = _parse(path.read_text())
        external = [r for r in page.refs if re.match(r"^(https?:)?//", r) or r.startswith("file:")]
        assert external == [], path
        for ref in page.refs:  # only embedded data, in-page anchors and sibling reports
            assert ref.startswith(("data:", "#")) or re.fullmatch(r"[A-Za-z0-9._-]+/report\.html", ref), (path, ref)
        assert "<link" not in path.read_text()


def test_script_in_a_description_comes_out_escaped(tmp_path):
    from synth import simple_sources

    from fieldtest.io.writers import write_run
    from fieldtest.runner.run import process_run

    evil = '<script>alert("x")</script><img src=x onerror=alert(1)>'
    run = write_run(tmp_path / "raw" / "EVIL", simple_sources(duration_s=30.0), fmt="csv", run_id="EVIL",
                    description=evil, vehicle="crh2-paper")
    assert process_run(run, tmp_path / "out").ok
    html = (tmp_path / "out" / "EVIL" / "report.html").read_text()
    assert "<script" not in html.lower()
    assert "&lt;script&gt;alert(&#34;x&#34;)&lt;/script&gt;" in html
    assert "<img src=x" not in html.lower() and "&lt;img src=x onerror=alert(1)&gt;" in html


def test_markup_in_a_description_reaches_the_pdf_as_text(tmp_path):
    from pypdf import PdfReader
    from synth import simple_sources

    from fieldtest.io.writers import write_run
    from fieldtest.runner.run import process_run

    # Typst markup, code, math, labels and comments, and HTML: all of it must come out as typed
    markup = r'*bold* _em_ #set page(fill: red) $x^2$ <lbl> @lbl [a](b) \ // not a comment `raw` = H ~ <b>&amp;'
    run = write_run(tmp_path / "raw" / "MARKUP", simple_sources(duration_s=30.0), fmt="csv", run_id="MARKUP",
                    description=markup, vehicle="crh2-paper")
    assert process_run(run, tmp_path / "out").ok
    text = "".join(page.extract_text() for page in PdfReader(tmp_path / "out" / "MARKUP" / "report.pdf").pages)
    squash = lambda s: "".join(s.split())  # noqa: E731 - the PDF's text extraction may move spaces
    assert squash(markup) in squash(text)


def test_a_pdf_typesetting_killed_leaves_nothing_in_tmp_and_the_next_report_removes_its_files(tmp_path):
    import os
    import signal
    import subprocess
    import sys

    from pypdf import PdfReader
    from synth import simple_sources

    from fieldtest.io.writers import write_run
    from fieldtest.report.build import build_run_report
    from fieldtest.runner.run import process_run

    run = write_run(tmp_path / "raw" / "KILL", simple_sources(duration_s=30.0), fmt="csv", run_id="KILL",
                    vehicle="crh2-paper")
    assert process_run(run, tmp_path / "out").ok
    root = tmp_path / "out" / "KILL"
    before = (root / "report.pdf").read_bytes()
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    # the report rebuilt in a process that is killed (SIGKILL: no clean-up runs) as Typst starts
    child = ("import os, signal, sys, typst\n"
             "from pathlib import Path\n"
             "from fieldtest.report.build import build_run_report\n"
             "typst.compile = lambda *a, **k: os.kill(os.getpid(), signal.SIGKILL)\n"
             "build_run_report(Path(sys.argv[1]))\n")
    done = subprocess.run([sys.executable, "-c", child, str(root)], env={**os.environ, "TMPDIR": str(tmp)},
                          capture_output=True, timeout=300)
    assert done.returncode == -signal.SIGKILL, done.stderr.decode()
    assert list(tmp.glob("fieldtest-pdf-*")) == []  # nothing left in the system's temporary folder
    left = list(root.glob(".report.pdf.*.tmp"))
    assert len(left) == 1 and (left[0] / "document.json").is_file()  # it was typesetting beside the PDF
    assert (root / "report.pdf").read_bytes() == before  # the PDF of the last report is whole
    build_run_report(root)
    assert list(root.glob(".report.pdf.*.tmp")) == []
    assert len(PdfReader(root / "report.pdf").pages) >= 1


def test_pdf_has_pages_and_the_numbers_as_text(run_report):
    from pypdf import PdfReader

    out, results, _ = run_report
    reader = PdfReader(out / "PULSE" / "report.pdf")
    assert len(reader.pages) >= 5
    text = " ".join(page.extract_text() for page in reader.pages)
    assert _num(results["fits"]["D3"]["C_per_deg"], 5) in text
    assert _num(results["fits"]["D3"]["E_per_m"], 5) in text
    assert "page 1 of" in text


def test_campaign_report(sim_campaign):
    from pypdf import PdfReader

    out, _, results = sim_campaign
    html = (out / "campaign.html").read_text()
    page = _parse(html)
    assert {"runs", "pooled"} <= set(page.ids)
    for run_id in results:
        assert f'href="{run_id}/report.html"' in html
    doc = json.loads((out / "campaign.json").read_text())
    assert _num(doc["pooled"]["D3"]["C_per_deg"]["estimate"], 5) in " ".join(page.text)
    assert len(PdfReader(out / "campaign.pdf").pages) >= 1
    # the runs table names each run's sync method in the words the run report uses, not its key
    rows = {r["run_id"]: r for r in doc["runs"]}
    assert {rows[k]["sync"]["method"] for k in ("PULSE", "XCORR")} == {"pulse", "xcorr"}
    for run_id, words in (("PULSE", "sync pulse"), ("XCORR", "cross-correlation")):
        row = re.search(rf"<tr>\s*<td[^>]*>{run_id}</td>.*?</tr>", html, re.S).group(0)
        assert f">{words}<" in row and f">{rows[run_id]['sync']['method']}<" not in row, row


def test_report_command_rebuilds_identically_but_for_the_timestamp(sim_campaign, hashes):
    """Nothing is recomputed; the lock records take the new reports' fingerprints (and nothing
    else of them changes), so verify passes and a re-run has nothing to do."""
    out = sim_campaign[0]
    before = (out / "PULSE" / "report.html").read_text()
    lock_path = out / "PULSE" / "fieldtest.lock.json"
    lock_before = json.loads(lock_path.read_text())
    def stage_outputs():  # the tables and JSON of the stages, without the lock record
        return {k: v for k, v in hashes(out / "PULSE").items()
                if k.endswith((".parquet", ".json")) and k != "fieldtest.lock.json"}

    before_outputs = stage_outputs()
    result = CliRunner().invoke(cli, ["report", str(out), "--no-pdf"])
    assert result.exit_code == 0, result.output
    after = (out / "PULSE" / "report.html").read_text()
    stamp = re.compile(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\+00:00")
    assert stamp.sub("T", before) == stamp.sub("T", after)
    assert stage_outputs() == before_outputs
    lock_after = json.loads(lock_path.read_text())
    html_print = lock_after["stages"]["report"]["outputs"].pop("report.html")
    assert html_print["sha256"] == "sha256:" + hashes(out / "PULSE")["report.html"]
    lock_before["stages"]["report"]["outputs"].pop("report.html")
    assert lock_after == lock_before
    result = CliRunner().invoke(cli, ["verify", str(out)])
    assert result.exit_code == 0, result.output


def test_report_command_takes_one_runs_folder(sim_campaign):
    out = sim_campaign[0]
    others = {p: p.stat().st_mtime_ns for p in out.glob("*/report.html") if p.parent.name != "PULSE"}
    campaign = (out / "campaign.html").stat().st_mtime_ns
    result = CliRunner().invoke(cli, ["report", str(out / "PULSE"), "--no-pdf"])
    assert result.exit_code == 0, result.output
    assert result.output.split() == [str(out / "PULSE" / "report.html")]
    assert {p: p.stat().st_mtime_ns for p in others} == others  # the other runs' reports untouched
    assert (out / "campaign.html").stat().st_mtime_ns == campaign


def test_report_command_leaves_predict_runs_alone(sim_campaign, tmp_path):
    """A `fieldtest predict` run has no calibration to report: `report` says so, and writes nothing into it
    (it wrote a calibration report of empty sections, and a report stage into the predict run's lock record)."""
    import shutil
    import tomllib

    import tomli_w

    out = sim_campaign[0]
    service = tmp_path / "service" / "PULSE"
    shutil.copytree(out.parent / "raw" / "PULSE", service)
    doc = tomllib.loads((service / "run.toml").read_text())
    (service / doc["sources"].pop("wheelset")["file"]).unlink()  # a service train: posture only
    (service / "run.toml").write_text(tomli_w.dumps(doc))
    pred = tmp_path / "pred"
    result = CliRunner().invoke(cli, ["predict", str(service.parent), "--coefficients", str(out / "coefficients.json"),
                                      "--out", str(pred)])
    assert result.exit_code == 0, result.output
    before = {p: p.read_bytes() for p in (pred / "PULSE").rglob("*") if p.is_file()}
    for folder in (pred, pred / "PULSE"):
        result = CliRunner().invoke(cli, ["report", str(folder), "--no-pdf"])
        assert result.exit_code == 2
        assert f"{folder} holds only `fieldtest predict` runs, which have no report" in result.output
    assert {p: p.read_bytes() for p in (pred / "PULSE").rglob("*") if p.is_file()} == before
    shutil.copytree(out / "PULSE", pred / "CAL")  # beside a calibration run, which is rebuilt
    result = CliRunner().invoke(cli, ["report", str(pred), "--no-pdf"])
    assert result.exit_code == 0, result.output
    assert result.stdout.split() == [str(pred / "CAL" / "report.html")]
    assert f"{pred / 'PULSE'}: skipped: a `fieldtest predict` run has no report" in result.stderr
    assert {p: p.read_bytes() for p in (pred / "PULSE").rglob("*") if p.is_file()} == before


def test_failed_run_still_gets_a_report_with_its_error(tmp_path):
    from synth import write_simple_run

    from fieldtest.runner.run import process_run

    run = write_simple_run(tmp_path / "raw" / "BAD", "csv", duration_s=5.0)
    (run / "posture.csv").write_bytes(b"")
    assert not process_run(run, tmp_path / "out").ok
    html = (tmp_path / "out" / "BAD" / "report.html").read_text()
    assert "status-failed" in html and "file is empty" in html


def test_the_fit_table_gives_both_standard_errors_and_the_sync_table_the_offsets(run_report):
    _, results, html = run_report
    fit = html[html.index('id="fit"'):html.index('id="peaks"')]
    for header in ("95 % interval", "s.e. (HAC)", "s.e. (clock)"):
        assert f"<th>{header}</th>" in fit, header
    d3 = results["fits"]["D3"]
    for key in ("C_per_deg", "E_per_m"):
        row = re.search(rf"<tr><td>D3</td><td>{key}</td>(.*?)</tr>", fit, re.S).group(1)
        cells = [unescape(c) for c in re.findall(r"<td[^>]*>(.*?)</td>", row, re.S)]
        assert cells[2:4] == [_num(d3["se_hac"][key], 3), _num(d3["se_clock"][key], 3)], key
    quality = html[html.index('id="quality"'):html.index('id="histories"')]
    assert f"{_num(results['sync']['offset_se_s'] * 1e3, 3)} ms" in unescape(quality)


def test_the_analytic_section_says_how_far_d3_is_from_the_vehicle_and_whether_its_interval_holds_it(run_report):
    _, results, html = run_report
    section = unescape(html[html.index('id="analytic"'):html.index('id="safety"')])
    a, d3 = results["analytic"], results["fits"]["D3"]
    for key in ("C_per_deg", "E_per_m"):
        row = re.search(rf"<tr><td>{key}</td>(.*?)</tr>", section, re.S).group(1)
        cells = re.findall(r"<td[^>]*>(.*?)</td>", row, re.S)
        lo, hi = d3["ci95"][key]
        assert cells[-2:] == [f"{d3[key] / a[key] - 1:+.1%}", "yes" if lo <= a[key] <= hi else "no"], key
    row = re.search(r"<tr><td>H_per_ms2</td>(.*?)</tr>", section, re.S).group(1)
    assert re.findall(r"<td[^>]*>(.*?)</td>", row, re.S)[-2:] == ["–", "–"]  # another sign convention
