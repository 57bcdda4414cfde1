"""OpenBLAS runs on one thread while a run's stages compute, and as before outside them."""

from __future__ import annotations

import dataclasses

import pytest
import threadpoolctl
from pool_probe import blas_threads as _blas_threads
from synth import write_simple_run

from fieldtest.runner import registry
from fieldtest.runner.blas import BLAS_VARIABLES, one_blas_thread
from fieldtest.runner.run import process_run


@pytest.fixture
def two_blas_threads(monkeypatch):
    """The BLAS libraries of NumPy and SciPy loaded, at two threads each, and none of the variables set."""
    import numpy  # noqa: F401
    import scipy.linalg  # noqa: F401

    for name in BLAS_VARIABLES:
        monkeypatch.delenv(name, raising=False)
    with threadpoolctl.threadpool_limits(limits=2, user_api="blas"):
        assert _blas_threads() and set(_blas_threads()) == {2}
        yield


def test_blas_runs_on_one_thread_inside_and_as_before_after(two_blas_threads):
    with one_blas_thread():
        assert set(_blas_threads()) == {1}
    assert set(_blas_threads()) == {2}


@pytest.mark.parametrize("name", BLAS_VARIABLES)
def test_a_thread_count_the_user_set_is_kept(two_blas_threads, monkeypatch, name):
    monkeypatch.setenv(name, "2")
    with one_blas_thread():
        assert set(_blas_threads()) == {2}


def test_every_stage_of_a_run_computes_with_one_blas_thread(two_blas_threads, tmp_path):
    run = write_simple_run(tmp_path / "raw" / "R1", duration_s=20.0)
    seen = {}

    def probe(stage):
        def func(ctx, params):
            seen[stage.name] = _blas_threads()
            return stage.func(ctx, params)
        return dataclasses.replace(stage, func=func)

    outcome = process_run(run, tmp_path / "out", pipeline=tuple(probe(s) for s in registry.STAGES),
                          stages=("ingest", "sync", "filter", "spectrum", "fit"))
    assert outcome.ok, outcome.errors
    assert {name: set(threads) for name, threads in seen.items()} == dict.fromkeys(
        ("ingest", "sync", "filter", "spectrum", "fit"), {1})
    assert set(_blas_threads()) == {2}  # the caller's (a notebook's) threads are back
