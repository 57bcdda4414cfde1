"""fieldtest installed from its wheel, run from an unrelated folder: nothing is missing.

The wheel is built from this checkout and installed into a new virtual environment. Its
dependencies come from the test environment's site-packages (a path entry, so that the
test needs no network and the checkout's editable install stays invisible); fieldtest
itself, its vehicles, its default parameters and its templates come from the wheel alone.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    root = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w", str(root / "dist"), str(REPO)],
                   check=True, capture_output=True)
    (wheel,) = (root / "dist").glob("fieldtest-*.whl")
    env_dir = root / "venv"
    venv.EnvBuilder(with_pip=True).create(env_dir)
    python = env_dir / "bin" / "python"
    site = Path(subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               check=True, capture_output=True, text=True).stdout.strip())
    (site / "test-deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    subprocess.run([str(python), "-m", "pip", "install", "--no-deps", "--quiet", str(wheel)], check=True,
                   capture_output=True)
    work = root / "elsewhere"  # an unrelated folder: no checkout above it
    work.mkdir()
    shutil.copytree(REPO / "data" / "raw" / "sample", work / "campaign", ignore=shutil.ignore_patterns("truth"))
    shutil.copy(REPO / "configs" / "campaigns" / "sample.toml", work / "campaign" / "fieldtest.toml")
    return env_dir / "bin", work


def _run(bin_dir: Path, work: Path, *args: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "FIELDTEST_VEHICLES")}
    return subprocess.run([str(bin_dir / "fieldtest"), *args], cwd=work, env=env, capture_output=True, text=True)


@pytest.fixture(scope="module")
def shipped(installed):
    """The installed command's run of the sample campaign as shipped: its outcome and OUT."""
    bin_dir, work = installed
    return _run(bin_dir, work, "run", "campaign", "--out", "out", "--set", "report.pdf=false"), work / "out"


def test_the_wheel_is_what_runs(installed):
    bin_dir, work = installed
    done = subprocess.run([str(bin_dir / "python"), "-c", "import fieldtest, fieldtest.data; print(fieldtest.__file__)"],
                          cwd=work, capture_output=True, text=True, check=True)
    assert str(REPO) not in done.stdout and "site-packages" in done.stdout


def test_sample_campaign_from_an_unrelated_folder_has_its_analytic_coefficients(shipped):
    done, out = shipped
    assert done.returncode == 0, done.stdout + done.stderr
    for run in ("R01", "R02", "R03"):
        res = json.loads((out / run / "results.json").read_text())
        assert res["analytic"] is not None and res["analytic"]["C_per_deg"] > 0, run
        # the campaign's fieldtest.toml was applied
        assert res["provenance"]["params"]["fit"]["min_duration_s"] == 0.05
    assert (out / "R01" / "report.html").is_file()


def test_simulate_coefficients_schema_and_python_m(installed):
    bin_dir, work = installed
    assert _run(bin_dir, work, "simulate", "sim", "--vehicle", "crh380a", "--duration-s", "5").returncode == 0
    coef = _run(bin_dir, work, "coefficients", "crh2-paper", "--json")
    assert coef.returncode == 0 and json.loads(coef.stdout)["C_per_deg"] == pytest.approx(0.1694, rel=0.01)
    assert json.loads(_run(bin_dir, work, "schema", "vehicle").stdout)["title"] == "Vehicle"
    version = subprocess.run([str(bin_dir / "python"), "-m", "fieldtest", "--version"], cwd=work,
                             capture_output=True, text=True)
    assert version.returncode == 0 and "fieldtest, version" in version.stdout


def test_init_drafts_process_to_the_shipped_coefficients(installed, shipped):
    bin_dir, work = installed
    drafted = work / "drafted"
    for run in ("R01", "R02", "R03"):
        shutil.copytree(work / "campaign" / run, drafted / run)
        (drafted / run / "run.toml").unlink()
        assert _run(bin_dir, work, "init", str(drafted / run)).returncode == 0
    done = _run(bin_dir, work, "run", "drafted", "--out", "out-drafted", "--set", "report.pdf=false")
    assert done.returncode == 0, done.stdout + done.stderr
    ran, out = shipped
    assert ran.returncode == 0, ran.stdout + ran.stderr
    for run in ("R01", "R02", "R03"):
        got = json.loads((work / "out-drafted" / run / "results.json").read_text())["fits"]["D3"]
        want = json.loads((out / run / "results.json").read_text())["fits"]["D3"]
        for key in ("C_per_deg", "E_per_m"):
            assert got[key] == pytest.approx(want[key], rel=0.01), (run, key)
