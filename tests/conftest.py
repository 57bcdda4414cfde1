from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path

import pytest
from hypothesis import settings

# CI replays the same examples every run (a red build must be reproducible); a developer's
# run explores new ones, and Hypothesis keeps what it finds in .hypothesis/ to replay.
settings.register_profile("ci", derandomize=True)
settings.load_profile("ci" if os.environ.get("CI") else "default")

sys.path.insert(0, str(Path(__file__).parent))


def tree_hashes(root: Path) -> dict[str, str]:
    """sha256 of every file under ``root``, by relative path (to prove raw data is untouched)."""
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


#: For the tests that start process pools (``--jobs 2``, Dask, a multiprocessing queue). Some of
#: them check that no pool's semaphore is left in /dev/shm, which any pool running beside them
#: would upset: `make test` runs the suite on several workers (pytest-xdist, ``--dist loadgroup``),
#: and sends every test of this group to one worker, one after another.
POOLS = pytest.mark.xdist_group("process_pools")

#: Fixtures that process whole campaigns (30–45 s each on a 2-core machine). pytest-xdist builds
#: a module or session fixture once in every worker that runs a test using it; the tests of each
#: of these go to one worker, so that it is built once.
SHARED_CAMPAIGNS = ("sim_campaign", "matrix", "installed")


def pytest_collection_modifyitems(items):
    for item in items:
        for name in SHARED_CAMPAIGNS:
            if name in getattr(item, "fixturenames", ()):
                item.add_marker(pytest.mark.xdist_group(name))


@pytest.fixture
def hashes():
    return tree_hashes


@pytest.fixture(scope="session")
def sim_campaign(tmp_path_factory):
    """A simulated campaign through every stage: (out folder, truth by run, results by run).

    PULSE: a four-minute field run with a sync pulse and deflections (CSV). XCORR: Case A,
    no pulse (Parquet). LEFT: Case B with leeward left, no pulse (European CSV). CALA and
    CALB: Case A and Case B (leeward left) with a pulse (MDF4 and TDMS).
    """
    import json

    from fieldtest.runner.campaign_runs import process_campaign
    from fieldtest.runner.simulate import simulate_to
    from fieldtest.sim.scenario import Scenario

    root = tmp_path_factory.mktemp("campaign")
    raw = root / "raw"
    common = {"gaps": 3, "spikes": 4, "bias_roll_deg": 0.05, "bias_lateral_m": 0.002}
    runs = [
        (Scenario(run_id="PULSE", case="field", duration_s=240.0, seed=11, deflections=True,
                  artefacts={**common, "pulse": True, "posture_offset_s": 2.2, "posture_drift_ppm": 70.0}), "csv"),
        (Scenario(run_id="XCORR", case="A", duration_s=60.0, seed=12,
                  artefacts={**common, "posture_offset_s": 4.1, "posture_drift_ppm": -60.0, "start_error_s": -1.3}),
         "parquet"),
        (Scenario(run_id="LEFT", case="B", duration_s=60.0, seed=13, leeward_side="left",
                  artefacts={**common, "posture_offset_s": 3.3}), "csv-eu"),
        (Scenario(run_id="CALA", case="A", duration_s=90.0, seed=14,
                  artefacts={**common, "pulse": True, "posture_offset_s": 2.9, "posture_drift_ppm": -40.0}), "mdf4"),
        (Scenario(run_id="CALB", case="B", duration_s=90.0, seed=15, leeward_side="left",
                  artefacts={**common, "pulse": True, "posture_offset_s": 3.6, "posture_drift_ppm": 55.0}), "tdms"),
    ]
    for scn, fmt in runs:
        simulate_to(scn, raw, fmt=fmt)
    out = root / "out"
    outcomes = process_campaign(raw, out)
    assert all(o.ok for o in outcomes), [o.errors for o in outcomes]
    truth = {scn.run_id: json.loads((raw / "truth" / f"{scn.run_id}.json").read_text()) for scn, _ in runs}
    results = {scn.run_id: json.loads((out / scn.run_id / "results.json").read_text()) for scn, _ in runs}
    return out, truth, results
