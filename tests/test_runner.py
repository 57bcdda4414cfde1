"""The pipeline runner: incremental stages, parameters, parallel and cluster runs, batch locks."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner
from conftest import POOLS
from synth import write_simple_run

from fieldtest.cli.main import cli

NO_PDF = ["--set", "report.pdf=false"]
FIELDTEST = [sys.executable, "-m", "fieldtest.cli"]


def _tree(root: Path) -> dict[str, tuple[int, str]]:
    import hashlib

    return {str(p.relative_to(root)): (p.stat().st_mtime_ns, hashlib.sha256(p.read_bytes()).hexdigest())
            for p in sorted(root.rglob("*")) if p.is_file() and p.name != "fieldtest.log"}


def _run(*args):
    return CliRunner().invoke(cli, ["run", *map(str, args), *NO_PDF, "--json"])


@pytest.fixture
def campaign(tmp_path):
    raw = tmp_path / "raw"
    for i, rid in enumerate(("R1", "R2")):
        write_simple_run(raw / rid, "csv", duration_s=40.0, seed=i)
    return raw, tmp_path / "out"


def _stages(result) -> dict[str, tuple[list[str], list[str]]]:
    assert result.exit_code == 0, result.output
    return {o["run_id"]: (o["ran"], o["skipped"]) for o in json.loads(result.output)}


ALL = ["ingest", "sync", "filter", "spectrum", "fit", "report"]


def test_the_campaign_step_reads_the_last_runs_tables_from_memory_then_lets_them_go(campaign, monkeypatch):
    from fieldtest.io.blocks import TableReader
    from fieldtest.io.tables import HELD
    from fieldtest.runner import campaign_runs as runner
    from fieldtest.stages.params import Params, ReportParams

    raw, out = campaign
    from_disk = []
    step, read = runner._finish_campaign, TableReader.read

    def spied_read(self, columns, start=0, stop=None):
        if HELD.get(self.path, columns) is None:
            from_disk.append(self.path)
        return read(self, columns, start, stop)

    def spied_step(*args):  # the tables the campaign step reads from disk
        monkeypatch.setattr(TableReader, "read", spied_read)
        step(*args)

    monkeypatch.setattr(runner, "_finish_campaign", spied_step)
    outcomes = runner.process_campaign(raw, out, params=Params(report=ReportParams(pdf=False)))
    assert [o.run_id for o in outcomes] == ["R1", "R2"] and all(o.ok for o in outcomes)
    assert (out / "coefficients.json").is_file()
    filtered = {run: out / run / "filter" / "filtered.parquet" for run in ("R1", "R2")}
    assert filtered["R1"] in from_disk  # the first run's table is read back...
    assert filtered["R2"] not in from_disk  # ...the last run's, which the process still held, is not
    assert not [name for name in HELD.entries if name.startswith(str(out.resolve()))]  # then it is let go


def test_second_run_skips_everything_and_touches_nothing(campaign):
    raw, out = campaign
    assert _stages(_run(raw, "--out", out)) == {"R1": (ALL, []), "R2": (ALL, [])}
    before = _tree(out)
    assert _stages(_run(raw, "--out", out)) == {"R1": ([], ALL), "R2": ([], ALL)}
    assert _tree(out) == before  # same bytes, same modification times


def test_changing_a_filter_parameter_reruns_filter_and_after(campaign):
    raw, out = campaign
    _run(raw, "--out", out)
    result = CliRunner().invoke(cli, ["run", str(raw), "--out", str(out), *NO_PDF, "--json",
                                      "--set", "filter.cutoff_hz=1.5"])
    after = ["filter", "spectrum", "fit", "report"]
    assert _stages(result) == {"R1": (after, ["ingest", "sync"]), "R2": (after, ["ingest", "sync"])}
    summary = json.loads((out / "R1" / "filter" / "summary.json").read_text())
    assert summary["params"]["cutoff_hz"] == 1.5


def test_status_says_what_would_run_and_why(campaign):
    raw, out = campaign
    _run(raw, "--out", out)
    result = CliRunner().invoke(cli, ["status", str(raw), "--out", str(out), *NO_PDF, "--set", "fit.n_peaks=2"])
    assert result.exit_code == 0, result.output
    assert "fit        run: parameters changed: n_peaks 3 → 2" in result.output
    assert "filter     skip (up to date)" in result.output
    assert "report     run: an earlier stage runs" in result.output


def test_changing_one_raw_file_reruns_only_that_run(campaign):
    raw, out = campaign
    _run(raw, "--out", out)
    write_simple_run(raw / "R2", "csv", duration_s=40.0, seed=9)  # the DAQ delivered a corrected log
    stages = _stages(_run(raw, "--out", out))
    assert stages["R1"] == ([], ALL)
    assert stages["R2"] == (ALL, [])


def test_force_and_from(campaign):
    raw, out = campaign
    _run(raw, "--out", out)
    assert _stages(_run(raw, "--out", out, "--from", "fit"))["R1"] == (["fit", "report"], ALL[:4])
    assert _stages(_run(raw, "--out", out, "--force"))["R1"] == (ALL, [])
    bad = CliRunner().invoke(cli, ["run", str(raw), "--out", str(out), "--from", "fitt"])
    assert bad.exit_code == 2 and "'fitt' is not a stage" in bad.output


def test_parameters_are_validated_with_hints(campaign, tmp_path):
    """Each problem is put down to where its key was set: the --set, or the campaign's file, never the
    pipeline definition that ships in the package and that they override."""
    raw, out = campaign
    result = CliRunner().invoke(cli, ["run", str(raw), "--out", str(out), "--set", "filter.cutof_hz=1"])
    assert result.exit_code == 2
    assert "Error: --set filter.cutof_hz=1: unknown key 'filter.cutof_hz'. Did you mean 'cutoff_hz'" in result.output
    result = CliRunner().invoke(cli, ["run", str(raw), "--out", str(out), "--set", "filter.cutoff_hz=-1"])
    assert result.exit_code == 2 and "Error: --set filter.cutoff_hz=-1: filter.cutoff_hz" in result.output
    config = tmp_path / "campaign.toml"
    config.write_text("[params.filter]\ncutoff_hz = -1\n")
    result = CliRunner().invoke(cli, ["run", str(raw), "--out", str(out), "--config", str(config),
                                      "--set", "fit.n_peaks=3"])
    assert result.exit_code == 2
    assert f"Error: {config}: filter.cutoff_hz: Input should be greater than 0" in result.output
    assert "params.toml" not in result.output


def test_pipeline_definition_covers_every_parameter():
    import tomllib

    from fieldtest.runner.params import PIPELINE_FILE, load_params
    from fieldtest.stages.params import Params

    data = tomllib.loads(PIPELINE_FILE.read_text())
    for name, field in Params.model_fields.items():
        section = field.annotation.model_fields
        missing = {k for k in section if getattr(getattr(Params(), name), k) is not None} - set(data[name])
        assert not missing, (name, missing)
    assert load_params()[0] == Params()


def test_killed_run_completes_on_the_next_invocation(tmp_path):
    from fieldtest.runner.simulate import simulate_to
    from fieldtest.sim.scenario import Scenario

    raw = tmp_path / "raw"
    simulate_to(Scenario(run_id="K", case="field", duration_s=900.0, seed=5, artefacts={"pulse": True}), raw,
                fmt="csv")
    ref_out, out = tmp_path / "ref", tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1] / "src")}
    cmd = [*FIELDTEST, "run", str(raw), *NO_PDF]
    proc = subprocess.Popen([*cmd, "--out", str(out)], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while not (out / "K" / "sync" / "summary.json").is_file() and time.time() < deadline:
        time.sleep(0.05)  # sync has finished: filter or a later stage is under way
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    again = subprocess.run([*cmd, "--out", str(out), "--json"], env=env, capture_output=True, text=True)
    assert again.returncode == 0, again.stderr
    ran = json.loads(again.stdout)[0]["ran"]
    assert "fit" in ran and "ingest" not in ran  # finished stages were kept, the rest redone
    subprocess.run([*cmd, "--out", str(ref_out)], env=env, check=True, capture_output=True)
    got = json.loads((out / "K" / "results.json").read_text())
    want = json.loads((ref_out / "K" / "results.json").read_text())
    for key in ("sync", "spectra", "fits", "peaks", "safety"):
        assert got[key] == want[key], key
    assert not list(out.rglob(".*.tmp*"))  # no half-written file left behind


def test_concurrent_batches_one_works_one_is_busy(campaign, tmp_path):
    raw, out = campaign
    batch = tmp_path / "batch.toml"
    batch.write_text(f'summary = "summary.json"\n[[campaigns]]\nraw = "{raw}"\nout = "{out}"\n'
                     'set = ["report.pdf=false"]\n')
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1] / "src")}
    first = subprocess.Popen([*FIELDTEST, "batch", str(batch)], env=env, stdout=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    while not (out / "fieldtest.log").is_file() and time.time() < deadline:
        time.sleep(0.02)  # the first batch holds the lock and has started work
    second = subprocess.run([*FIELDTEST, "batch", str(batch)], env=env, capture_output=True, text=True)
    first_out, _ = first.communicate(timeout=120)
    assert first.returncode == 0, first_out
    assert second.returncode == 75, second.stdout + second.stderr
    assert "busy" in second.stdout
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["exit_code"] in (0, 75)
    for rid in ("R1", "R2"):
        assert json.loads((out / rid / "results.json").read_text())["status"] == "ok"
        json.loads((out / rid / "fieldtest.lock.json").read_text())
    third = subprocess.run([*FIELDTEST, "batch", str(batch)], env=env, capture_output=True, text=True)
    assert third.returncode == 0 and third.stdout.count("unchanged") == 2


def test_batch_file_errors_exit_2(tmp_path):
    bad = tmp_path / "b.toml"
    bad.write_text("[[campaigns]]\nraww = 'x'\n")
    result = CliRunner().invoke(cli, ["batch", str(bad)])
    assert result.exit_code == 2 and "unknown key 'campaigns.0.raww'" in result.output


@POOLS
def test_parallel_jobs_and_a_worker_failure(campaign):
    raw, out = campaign
    (raw / "R2" / "posture.csv").write_text("time_s,roll_deg,lateral_mm\n")  # header only
    result = CliRunner().invoke(cli, ["run", str(raw), "--out", str(out), *NO_PDF, "--json", "--jobs", "2"])
    assert result.exit_code == 1
    outcome = {o["run_id"]: o for o in json.loads(result.output)}
    assert outcome["R1"]["status"] == "ok"
    assert outcome["R2"]["status"] == "failed" and "no data rows" in outcome["R2"]["errors"][0]["message"]


_MAIN_IMPORTS = """
import atexit, json, sys
atexit.register(lambda: print(json.dumps({m: m in sys.modules for m in ("scipy", "matplotlib", "polars", "pint")}),
                              file=sys.stderr))
from fieldtest.cli.main import main
sys.argv = ["fieldtest", *sys.argv[1:]]
main()
"""


def _assert_same_campaign_files(one: Path, two: Path) -> None:
    """campaign.json and coefficients.json of two output folders are the same but for when they were written."""
    for name in ("campaign.json", "coefficients.json"):
        a, b = (json.loads((d / name).read_text()) for d in (one, two))
        for doc in (a, b):
            doc.pop("generated", None)
            doc.get("provenance", {}).pop("generated", None)
        assert a == b, name


@POOLS
def test_jobs_2_leaves_the_imports_to_the_workers_and_writes_the_campaign_files_jobs_1_writes(campaign, tmp_path):
    """The main process of --jobs 2 hands out runs and the campaign step: it imports none of the
    libraries the stages use, and the campaign files come out as --jobs 1 writes them."""
    raw, _ = campaign
    one, two = tmp_path / "one", tmp_path / "two"
    assert CliRunner().invoke(cli, ["run", str(raw), "--out", str(one), *NO_PDF, "--jobs", "1"]).exit_code == 0
    done = subprocess.run([sys.executable, "-c", _MAIN_IMPORTS, "run", str(raw), "--out", str(two), *NO_PDF,
                           "--jobs", "2", "--json"], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stderr.strip().splitlines()[-1]) == dict.fromkeys(("scipy", "matplotlib", "polars",
                                                                              "pint"), False)
    _assert_same_campaign_files(one, two)
    assert (two / "campaign.html").is_file()


@POOLS
def test_the_campaign_step_waits_in_a_worker_for_the_last_run(tmp_path):
    """--jobs 2 queues the campaign step behind the runs: the worker that runs out of runs
    takes it, loads its libraries and waits while the other finishes the long run. The step
    starts only once every run is back, so the campaign files hold that run too, and are
    what --jobs 1 writes."""
    raw = tmp_path / "raw"
    for i, (name, duration_s) in enumerate((("A", 20.0), ("B", 20.0), ("C", 300.0))):  # C runs long after A and B
        write_simple_run(raw / name, duration_s=duration_s, seed=i, C=0.13 + 0.01 * i)
    one, two = tmp_path / "one", tmp_path / "two"
    for out, jobs in ((one, "1"), (two, "2")):
        result = CliRunner().invoke(cli, ["run", str(raw), "--out", str(out), *NO_PDF, "--jobs", jobs])
        assert result.exit_code == 0, result.output
    campaign = json.loads((two / "campaign.json").read_text())
    assert [(r["run_id"], r["status"]) for r in campaign["runs"]] == [("A", "ok"), ("B", "ok"), ("C", "ok")]
    fitted_c = json.loads((two / "C" / "results.json").read_text())["fits"]["D3"]["C_per_deg"]
    assert campaign["runs"][2]["fits"]["D3"]["C_per_deg"] == fitted_c
    _assert_same_campaign_files(one, two)


def test_a_pool_starts_the_runs_with_the_most_raw_data_first(tmp_path):
    from fieldtest.runner.campaign_runs import _longest_first

    sizes = {"R1": 10, "R2": 3000, "R3": 10, "R4": 200}
    for name, size in sizes.items():
        (tmp_path / name).mkdir()
        (tmp_path / name / "log.csv").write_bytes(b"x" * size)
        (tmp_path / name / "run.toml").write_text("")
    (tmp_path / "R1" / "sub").mkdir()  # folders are not counted
    gone = tmp_path / "R5"  # a folder that went away counts as empty, and its run reports it
    order = _longest_first([tmp_path / n for n in sizes] + [gone])
    assert [p.name for p in order] == ["R2", "R4", "R1", "R3", "R5"]  # equal sizes keep their order


@POOLS  # its events are named semaphores in /dev/shm, which the pool tests count
def test_a_gate_says_go_or_give_up_once_the_parent_has_decided():
    import threading

    from fieldtest.runner import pool

    opened, shut = pool.Gate(), pool.Gate()
    answers = {}
    waiters = [threading.Thread(target=lambda g=g, k=k: answers.__setitem__(k, g.wait()))
               for k, g in (("opened", opened), ("shut", shut))]
    for w in waiters:
        w.start()
    time.sleep(0.2)
    assert answers == {}  # both wait for the word
    opened.open()
    shut.shut()
    for w in waiters:
        w.join(5)
    assert answers == {"opened": True, "shut": False}
    with pytest.raises(RuntimeError, match="local pool"):
        pool.released()  # no pool's gate in this process


@pytest.fixture
def user_threads(monkeypatch):
    """None of the thread-pool variables set, but the user's own MKL_NUM_THREADS=3; gives the
    variables a worker must see for a number of threads (OpenBLAS always at one)."""
    from fieldtest.runner import pool

    for name in pool.THREAD_VARIABLES:
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("MKL_NUM_THREADS", "3")
    return lambda threads: {**dict.fromkeys(pool.THREAD_VARIABLES, str(threads)), "OPENBLAS_NUM_THREADS": "1",
                            "MKL_NUM_THREADS": "3"}


@POOLS
@pytest.mark.parametrize("threads", [1, 2])
def test_pool_workers_size_their_libraries_thread_pools_to_their_cores(user_threads, threads):
    """Each worker of --jobs N gets the cores it has to itself for its libraries' thread pools
    (without this, every library in every worker starts one thread per core); a setting of the
    user's own is kept, and the parent's environment is left as it was."""
    import pool_probe

    from fieldtest.runner import pool

    before = dict(os.environ)
    executor, close = pool.executor(2, None, threads=threads)
    try:
        seen = executor.submit(pool_probe.thread_pools, pool.THREAD_VARIABLES).result(timeout=300)
    finally:
        close()
    assert seen["env"] == user_threads(threads)
    assert (seen["polars"], seen["arrow"]) == (threads, threads)
    assert seen["openblas"] == [1]  # NumPy's OpenBLAS: no thread to spin beside the run's work
    assert dict(os.environ) == before


@POOLS
@pytest.mark.slow
def test_a_local_dask_clusters_workers_get_one_thread_per_library(user_threads):
    pytest.importorskip("distributed")
    from fieldtest.runner import pool

    executor, close = pool.executor(1, "local")
    try:
        seen = {name: executor.submit(os.getenv, name).result(timeout=300) for name in pool.THREAD_VARIABLES}
    finally:
        close()
    assert seen == user_threads(1)


@POOLS
@pytest.mark.slow
def test_local_dask_cluster_gives_the_same_numbers(campaign, tmp_path):
    pytest.importorskip("distributed")
    raw, out = campaign
    one, dask = tmp_path / "one", tmp_path / "dask"
    assert CliRunner().invoke(cli, ["run", str(raw), "--out", str(one), *NO_PDF, "--jobs", "1"]).exit_code == 0
    result = CliRunner().invoke(cli, ["run", str(raw), "--out", str(dask), *NO_PDF, "--scheduler", "local",
                                      "--jobs", "2"])
    assert result.exit_code == 0, result.output
    for rid in ("R1", "R2"):
        a = json.loads((one / rid / "results.json").read_text())
        b = json.loads((dask / rid / "results.json").read_text())
        for key in ("sync", "spectra", "fits", "peaks", "safety", "analytic"):
            assert a[key] == b[key], (rid, key)


def test_the_command_freezes_what_the_stage_imports_made_and_leaves_a_library_users_process_alone(tmp_path):
    """fieldtest's own process moves the objects its stage imports made out of the garbage
    collector's way (gc.freeze); a process that calls process_run, a notebook, keeps its own."""
    run = write_simple_run(tmp_path / "raw" / "R1", duration_s=20.0)
    probe = "import atexit, gc, sys\natexit.register(lambda: print('frozen', gc.get_freeze_count(), file=sys.stderr))\n"
    command = probe + ("from fieldtest.cli.main import main\n"
                       f"sys.argv = ['fieldtest', 'run', {str(run.parent)!r}, '--out', {str(tmp_path / 'a')!r}, "
                       f"{NO_PDF[0]!r}, {NO_PDF[1]!r}]\nmain()\n")
    library = probe + ("from pathlib import Path\nfrom fieldtest.runner.run import process_run\n"
                       f"assert process_run(Path({str(run)!r}), Path({str(tmp_path / 'b')!r})).ok\n")
    frozen = {}
    for name, code in (("command", command), ("library", library)):
        done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr
        frozen[name] = int(re.search(r"frozen (\d+)", done.stderr).group(1))
    assert frozen["command"] > 10_000  # the modules, classes and functions of scipy and fieldtest
    assert frozen["library"] == 0
