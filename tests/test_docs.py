"""The run.toml reference holds: every TOML example parses, and every worked export reads as it says."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest
import tomli_w
from daq import ingest

DOC = Path(__file__).parent.parent / "docs" / "run-toml.md"
BLOCKS = re.findall(r"```(\w+)\n(.*?)```", DOC.read_text(encoding="utf-8"), flags=re.S)
POSTURE = {"format": "csv", "file": "p.csv", "time": "t",
           "channels": {"roll": {"column": "r", "unit": "deg"}, "lateral": {"column": "y", "unit": "m"}}}


def _document(snippet: str) -> dict:
    """A snippet as a whole run.toml: a leeward side and a posture source where it shows none."""
    doc = tomllib.loads(snippet)
    doc.setdefault("leeward_side", "right")
    doc.setdefault("sources", {}).setdefault("posture", POSTURE)
    return doc


def test_every_toml_example_in_the_reference_is_valid():
    from fieldtest.io.runconfig import parse_run_config

    snippets = [body for lang, body in BLOCKS if lang == "toml"]
    assert len(snippets) >= 6
    for snippet in snippets:
        doc = tomllib.loads(snippet)
        if any("format" not in spec for spec in doc.get("sources", {}).values()):
            continue  # a channel table shown on its own
        parse_run_config(tomli_w.dumps(_document(snippet)))


WORKED = [(BLOCKS[i][1], BLOCKS[i + 1][1]) for i in range(len(BLOCKS) - 1)
          if BLOCKS[i][0] == "text" and BLOCKS[i + 1][0] == "toml"]


@pytest.mark.parametrize("text, snippet", WORKED, ids=[tomllib.loads(t)["sources"].popitem()[1]["file"]
                                                       for _, t in WORKED])
def test_worked_examples_read_as_documented(tmp_path, text, snippet):
    doc = _document(snippet)
    run = tmp_path / "R"
    run.mkdir()
    for spec in doc["sources"].values():
        if spec is POSTURE:
            (run / "p.csv").write_text("t,r,y\n0,0.1,0.001\n0.003846,0.1,0.001\n0.007692,0.1,0.001\n")
        else:
            (run / spec["file"]).write_bytes(text.encode(spec.get("encoding", "utf-8")))
    (run / "run.toml").write_text(tomli_w.dumps(doc))
    outcome, tables = ingest(run, tmp_path / "out")
    assert outcome.ok, outcome.errors
    (name,) = [n for n, s in doc["sources"].items() if s is not POSTURE]
    cols, meta = tables[name]
    assert cols["time_s"].size == 3
    assert all(v.size == 3 for v in cols.values())


def test_the_api_walkthrough_runs(tmp_path, monkeypatch):
    import shutil

    repo = DOC.parent.parent
    shutil.copytree(repo / "data" / "raw" / "sample", tmp_path / "data" / "raw" / "sample")
    (tmp_path / "configs" / "campaigns").mkdir(parents=True)
    shutil.copy(repo / "configs" / "campaigns" / "sample.toml", tmp_path / "configs" / "campaigns")
    monkeypatch.chdir(tmp_path)
    text = (repo / "docs" / "api.md").read_text(encoding="utf-8")
    code = "\n".join(re.findall(r"```python\n(.*?)```", text, flags=re.S))
    namespace: dict = {}
    exec(compile(code, "docs/api.md", "exec"), namespace)  # noqa: S102 - the documented example, as a user runs it
    assert all(o.ok for o in namespace["outcomes"])
    assert namespace["fits"].loc[("D3", "C_per_deg"), "estimate"] == namespace["d3"]["C_per_deg"]
    assert (tmp_path / "reports" / "notebook" / "R03-D3.png").stat().st_size > 10_000


def test_open_names_what_is_wrong_with_the_folder(tmp_path):
    import fieldtest
    from fieldtest.errors import ConfigError

    with pytest.raises(ConfigError, match="missing: is not a folder"):
        fieldtest.open(tmp_path / "missing")
    with pytest.raises(ConfigError, match="holds no results.json of a run"):
        fieldtest.open(tmp_path)
