"""A run processed in small blocks gives what the whole record gives: every seam is invisible.

The block size is set by ``pipeline.memory_mb``; at 256 MB the blocks are 8192 rows (about
30 s at 260 Hz), so the simulated runs here cross several seams. Known answers: the whole
record's own functions (numpy's median, ``lowpass_valid``, scipy's Welch and find_peaks).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import signal as sp_signal

from fieldtest.core.blocks import LaggedProducts, block_rows, median
from fieldtest.core.dsp import lowpass_valid, welch_psd
from fieldtest.core.envelope import Envelope, minmax_envelope
from fieldtest.core.peaks import PeakFinder, largest_peaks
from fieldtest.core.quality import channel_problems, channel_problems_blocks
from fieldtest.core.safety import ExceedanceFinder, exceedances
from fieldtest.core.timebase import check_time, check_time_blocks
from fieldtest.core.xcorr import _xcorr_lag
from fieldtest.io.blocks import TableReader, TableWriter
from fieldtest.io.tables import read_table
from fieldtest.stages.blocked import lowpassed_blocks

FS = 260.0
SMALL = 256  # pipeline.memory_mb that gives the smallest blocks


def _chunks(x, size):
    return lambda: (x[i:i + size] for i in range(0, x.size, size))


@pytest.mark.parametrize("n", [1, 2, 999, 1000, 20001])
def test_the_median_of_blocks_is_numpys_exactly(n):
    rng = np.random.default_rng(n)
    x = np.round(rng.normal(70e3, 4e3, n), 1)  # ties, as loads logged to 0.1 N have
    x[rng.random(n) < 0.05] = np.nan
    want = float(np.nanmedian(x)) if np.isfinite(x).any() else math.nan
    got = median(_chunks(x, 777), gather=100)  # far fewer held than there are values: several passes
    assert got == want or (math.isnan(got) and math.isnan(want))


def test_the_median_of_a_constant_and_of_signed_values():
    assert median(_chunks(np.full(5000, 3.25), 64), gather=10) == 3.25
    x = np.concatenate([-np.arange(1, 1001.0), np.arange(0, 1000.0), [-0.0]])
    assert median(_chunks(x, 100), gather=10) == np.median(x)


def test_lagged_products_over_blocks_equal_the_whole_correlation():
    rng = np.random.default_rng(1)
    ref = np.cumsum(rng.normal(size=12000))
    sig = np.roll(ref, 9) + rng.normal(size=ref.size)
    lags = np.arange(-40, 41)
    _, whole = _xcorr_lag(ref, sig, lags)
    for size in (25, 1000, 12000):  # blocks shorter than the largest lag too
        products = LaggedProducts(40)
        for i in range(0, ref.size, size):
            products.add(ref[i:i + size], sig[i:i + size])
        np.testing.assert_allclose(products.correlation(), whole, atol=1e-12)


def test_an_envelope_built_from_blocks_is_the_whole_records():
    rng = np.random.default_rng(2)
    n = 250_003
    t, x = np.arange(n) / FS, np.cumsum(rng.normal(size=n))
    x[rng.random(n) < 0.01] = np.nan
    x[40_000:46_000] = np.nan  # whole bins without a value
    env = Envelope(n, n_bins=800)
    for i in range(0, n, 8192):
        env.add(t[i:i + 8192], x[i:i + 8192], start=i)
    for got, want in zip(env.result(), minmax_envelope(t, x, n_bins=800), strict=True):
        np.testing.assert_array_equal(got, want)


def _envelope_by_hand(t, x, n_bins):
    """The envelope's definition, one bin at a time: equal bins of n // n_bins rows, each giving
    its first lowest and first highest finite sample in time order (a bin of NaN: its first
    time twice, with NaN), then the rows past the last bin as they are."""
    n = x.size
    if n <= 2 * n_bins:
        return t, x
    size = n // n_bins
    tt, xx = [], []
    for b in range(n_bins):
        seg = x[b * size:(b + 1) * size]
        finite = ~np.isnan(seg)
        if not finite.any():
            tt += [t[b * size]] * 2
            xx += [np.nan, np.nan]
            continue
        lo = int(np.flatnonzero(seg == seg[finite].min())[0])
        hi = int(np.flatnonzero(seg == seg[finite].max())[0])
        for i in sorted((lo, hi)):
            tt.append(t[b * size + i])
            xx.append(seg[i])
    return np.r_[tt, t[n_bins * size:]], np.r_[xx, x[n_bins * size:]]


@pytest.mark.parametrize(("n", "n_bins", "block"), [(10_007, 40, 333), (10_007, 40, 10_007), (9_000, 4_500, 100),
                                                    (5_003, 7, 1)])
def test_an_envelope_is_each_bins_first_lowest_and_highest_sample_in_time_order(n, n_bins, block):
    rng = np.random.default_rng(5)
    t = np.arange(n) / FS
    x = np.round(rng.normal(size=n), 1)  # ties: the first sample that reaches the extreme is the one kept
    x[rng.random(n) < 0.05] = np.nan
    x[300:1_000] = np.nan  # whole bins without a value, for the bins of 250 rows
    env = Envelope(n, n_bins=n_bins)
    for a in range(0, n, block):
        env.add(t[a:a + block], x[a:a + block], start=a)
    for got, want in zip(env.result(), _envelope_by_hand(t, x, n_bins), strict=True):
        np.testing.assert_array_equal(got, want)


def test_an_envelope_refuses_blocks_out_of_order():
    env = Envelope(10_000, n_bins=10)
    env.add(np.arange(100.0), np.zeros(100), start=0)
    with pytest.raises(ValueError, match="starts at row 100, not 200"):
        env.add(np.arange(100.0), np.zeros(100), start=200)


def test_peaks_found_in_blocks_are_find_peaks_on_the_whole_record():
    rng = np.random.default_rng(3)
    sos = sp_signal.butter(4, 2.0, fs=FS, output="sos")
    D = sp_signal.sosfiltfilt(sos, rng.normal(size=150_000))
    valid = rng.random(D.size) > 0.002
    mag = np.where(valid, np.abs(D), -np.inf)
    idx, _ = sp_signal.find_peaks(mag, distance=int(3 * FS))
    want = np.sort(idx[np.argsort(mag[idx])[::-1][:5]])
    assert np.array_equal(largest_peaks(D, sfreq_hz=FS, n=5, valid=valid), want)
    for keep in (5, 50, 10_000):  # too few candidates kept: the finder says so instead of guessing
        finder = PeakFinder(sfreq_hz=FS, n=5, keep=keep)
        for a in range(0, D.size, 8192):
            lo, hi = max(0, a - 64), min(D.size, a + 8192 + 64)
            finder.add(D[lo:hi], start=lo, valid=valid[lo:hi], own=(a, a + 8192))
        got = finder.indices()
        assert got is None or np.array_equal(got, want)
        if keep >= 50:
            assert np.array_equal(got, want)


def test_an_exceedance_across_a_seam_is_one_event():
    t = np.arange(1000) / FS
    x = np.where((t > 1.0) & (t < 2.5), 0.9, 0.1)
    x[400] = -0.95  # the extreme, in the second block, keeps its sign
    whole = exceedances("D", t, x, limit=0.8)
    finder = ExceedanceFinder("D", limit=0.8)
    for a in (0, 300, 600):
        finder.add(t[a:a + 300], x[a:a + 300], start=a)
    assert finder.events() == whole and len(whole) == 1 and whole[0].max == -0.95


def test_time_and_channel_checks_in_blocks_match_the_whole_column():
    t = np.arange(30_000) / FS
    t = np.delete(t, np.r_[1000:1010, 8191, 20000:20300])  # gaps, one at a block seam
    blocks = lambda: ((a, t[a:a + 8192 + 1]) for a in range(0, t.size, 8192))  # noqa: E731
    assert check_time_blocks(blocks, n=t.size) == check_time(t)
    x = np.sin(t)
    x[8150:8230] = x.max() + 1.0  # clipped across the seam: one run of 80
    x[5] = np.nan
    assert channel_problems_blocks("roll", _chunks(x, 8192), unit_label="deg") == \
        channel_problems("roll", x, unit_label="deg")
    assert "runs of up to 80" in channel_problems("roll", x, unit_label="deg")[0][0]


@pytest.mark.parametrize("threads", [1, 2])
def test_filtering_in_blocks_equals_the_whole_record(tmp_path, threads):
    rng = np.random.default_rng(4)
    n = 60_000
    x = np.cumsum(rng.normal(size=n)) * 0.01
    y = np.cumsum(rng.normal(size=n)) * 0.02
    valid = np.ones(n, dtype=bool)
    valid[10_000:10_050] = False  # gaps: stretches filtered apart, one across a seam
    valid[16_380:16_400] = False
    path = tmp_path / "a.parquet"
    with TableWriter(path, {}) as writer:
        for a in range(0, n, 7000):
            writer.write({"time_s": np.arange(a, min(n, a + 7000)) / FS, "valid": valid[a:a + 7000],
                          "x": x[a:a + 7000], "y": y[a:a + 7000]})
    cutoffs = {"x": 1.0, "y": 2.0}

    def in_blocks(threads: int) -> tuple[dict, dict]:
        got = {c: np.empty(n) for c in cutoffs}
        ok = {c: np.zeros(n, dtype=bool) for c in cutoffs}
        for a, b, filtered, kept, _ in lowpassed_blocks(TableReader(path), cutoffs, block=8192, sfreq_hz=FS,
                                                        edge_s=0.5, threads=threads):
            for c in cutoffs:
                got[c][a:b], ok[c][a:b] = filtered[c], kept[c]
        return got, ok

    got, ok = in_blocks(threads)
    for c, signal in (("x", x), ("y", y)):
        want, keep = lowpass_valid(signal, valid, sfreq_hz=FS, cutoff_hz=cutoffs[c], edge_s=0.5)
        assert np.array_equal(ok[c], keep), c
        scale = np.nanmax(np.abs(want))
        assert np.nanmax(np.abs(got[c] - want)) <= 1e-9 * scale, c
    if threads > 1:  # columns filtered at once give the very numbers of one at a time
        one, _ = in_blocks(1)
        for c in cutoffs:
            assert np.array_equal(one[c], got[c], equal_nan=True), c


def test_the_block_size_follows_the_memory_budget():
    assert block_rows(SMALL, 30) == 8192
    assert block_rows(4096, 30) > 20 * block_rows(1024, 30) / 10  # more memory, longer blocks
    assert block_rows(1024, 30) % 4096 == 0


def _numbers(a, b, path=""):
    """Every differing value of two JSON documents (relative 1e-9 for numbers)."""
    if isinstance(a, dict):
        assert set(a) == set(b), path
        return [d for k in a if k not in ("provenance", "generated") for d in _numbers(a[k], b[k], f"{path}/{k}")]
    if isinstance(a, list):
        assert len(a) == len(b), path
        return [d for i, (x, y) in enumerate(zip(a, b, strict=True)) for d in _numbers(x, y, f"{path}[{i}]")]
    if isinstance(a, float) and isinstance(b, float):
        return [] if a == b or abs(a - b) <= 1e-9 * max(abs(a), abs(b)) else [(path, a, b)]
    return [] if a == b else [(path, a, b)]


def test_a_campaign_in_small_blocks_gives_the_whole_records_results(sim_campaign, tmp_path):
    from fieldtest.runner.campaign_runs import process_campaign
    from fieldtest.stages.params import Params, PipelineParams

    out, _, results = sim_campaign
    blocked = tmp_path / "blocked"
    outcomes = process_campaign(out.parent / "raw", blocked, params=Params(pipeline=PipelineParams(memory_mb=SMALL)))
    assert all(o.ok for o in outcomes), [o.errors for o in outcomes]
    for run, whole in results.items():
        got = json.loads((blocked / run / "results.json").read_text())
        assert _numbers(got, whole) == [], run
        assert got["peaks"] == whole["peaks"] or _numbers(got["peaks"], whole["peaks"]) == []
        assert [e["start_s"] for e in got["safety"]["exceedances"]] == \
            [e["start_s"] for e in whole["safety"]["exceedances"]]
        for table in ("sync/aligned.parquet", "filter/filtered.parquet", "fit/predicted.parquet"):
            a, _ = read_table(blocked / run / table)
            b, _ = read_table(out / run / table)
            assert a.keys() == b.keys()
            for name in a:
                if a[name].dtype == bool:
                    assert np.array_equal(a[name], b[name]), (run, table, name)
                else:
                    scale = np.nanmax(np.abs(b[name])) if np.isfinite(b[name]).any() else 1.0
                    assert np.allclose(a[name], b[name], rtol=0, atol=1e-9 * scale, equal_nan=True), (run, table, name)
    assert _numbers(json.loads((blocked / "coefficients.json").read_text()),
                    json.loads((out / "coefficients.json").read_text())) == []


def test_a_grid_too_long_to_hold_goes_through_a_temporary_table_to_the_same_aligned_table(tmp_path, monkeypatch):
    """Sync holds its grid between its two passes while it fits the hand-off's budget (an
    hour does), and spills it to a temporary table beyond: the aligned table is the same."""
    from synth import write_simple_run

    from fieldtest.io.tables import HELD
    from fieldtest.runner.run import process_run
    from fieldtest.stages import sync
    from fieldtest.stages.params import Params, PipelineParams

    run = write_simple_run(tmp_path / "raw" / "R1", duration_s=60.0)  # two grid blocks at SMALL
    params = Params(pipeline=PipelineParams(memory_mb=SMALL))
    assert not process_run(run, tmp_path / "held", params=params, stages=("ingest", "sync")).errors
    opened = []

    class Writer(sync.TableWriter):
        def __init__(self, path, meta, **kw):
            opened.append(path.name)
            super().__init__(path, meta, **kw)

    monkeypatch.setattr(sync, "TableWriter", Writer)
    monkeypatch.setattr(HELD, "budget_bytes", 64 * 1024)
    assert not process_run(run, tmp_path / "spilled", params=params, stages=("ingest", "sync")).errors
    assert opened == [".grid.parquet.tmp.parquet", "aligned.parquet"]
    held, spilled = (tmp_path / d / "R1" / "sync" for d in ("held", "spilled"))
    assert (spilled / "aligned.parquet").read_bytes() == (held / "aligned.parquet").read_bytes()
    assert sorted(p.name for p in spilled.iterdir()) == sorted(p.name for p in held.iterdir())  # no grid left


def test_a_held_table_is_read_as_read_only_views_of_it_and_its_file_holds_the_same(tmp_path):
    """Row ranges of a table held in memory are read-only views of it, not copies."""
    from fieldtest.io.tables import HELD

    t = np.arange(1000) / FS
    path = tmp_path / "held.parquet"
    try:
        with TableWriter(path, {"what": "test"}) as writer:
            writer.write({"time_s": t, "x": np.sin(t)})
        reader = TableReader(path)
        whole = reader.read(["x"])["x"]
        part = reader.read(["x"], 100, 700)["x"]
        assert np.shares_memory(part, whole) and not part.flags.writeable
        np.testing.assert_array_equal(part, np.sin(t[100:700]))
        HELD.forget(tmp_path)  # from the file now: the same numbers
        arrays, meta = read_table(path)
        np.testing.assert_array_equal(arrays["x"], np.sin(t))
        assert meta["what"] == "test"
    finally:
        HELD.forget(tmp_path)


def test_float_columns_are_stored_byte_stream_split_bit_for_bit_and_smaller(tmp_path):
    """The store's tables split float columns into byte streams before lz4: the same bits come
    back, from the file, and a slowly varying signal takes less room than plain lz4 gives it."""
    import pyarrow.parquet as pq

    from fieldtest.io.tables import HELD

    rng = np.random.default_rng(3)
    t = np.arange(200_000) / FS
    x = 0.3 * np.sin(2 * np.pi * 0.4 * t) + 1e-3 * rng.standard_normal(t.size)  # a measured, noisy signal
    valid = x > -0.2
    path = tmp_path / "split.parquet"
    try:
        with TableWriter(path, {"what": "test"}) as writer:
            writer.write({"time_s": t, "x": x, "valid": valid})
        HELD.forget(tmp_path)
        arrays, _ = read_table(path)
        assert arrays["x"].tobytes() == x.tobytes() and arrays["time_s"].tobytes() == t.tobytes()
        np.testing.assert_array_equal(arrays["valid"], valid)
        group = pq.ParquetFile(path).metadata.row_group(0)
        column = {group.column(i).path_in_schema: group.column(i) for i in range(group.num_columns)}
        assert "BYTE_STREAM_SPLIT" in column["x"].encodings and "BYTE_STREAM_SPLIT" in column["time_s"].encodings
        assert "BYTE_STREAM_SPLIT" not in column["valid"].encodings
        plain = tmp_path / "plain.parquet"
        pq.write_table(pq.read_table(path), plain, compression="lz4", use_dictionary=False)
        assert path.stat().st_size < 0.9 * plain.stat().st_size
    finally:
        HELD.forget(tmp_path)


def test_channel_checks_take_the_extremes_of_the_finite_samples_only():
    x = np.linspace(-2.0, 3.0, 5000)  # lateral in m: 3 m is implausible, and is the largest finite sample
    x[[10, 4000]] = [np.nan, np.inf]  # an inf would be the maximum, and a NaN would poison min() and max()
    problems, implausible = channel_problems_blocks("lateral", _chunks(x, 1024), unit_label="m")
    assert problems == [] and len(implausible) == 1
    assert implausible[0].startswith("lateral reaches 3 in internal units")


def test_predict_in_small_blocks_gives_the_whole_records_prediction(sim_campaign, tmp_path):
    from fieldtest.runner.campaign_runs import predict_campaign, predict_params

    out, _, _ = sim_campaign
    doc = json.loads((out / "coefficients.json").read_text())
    raw = out.parent / "raw"
    small = predict_campaign(raw, tmp_path / "small", params=predict_params(doc, memory_mb=SMALL))
    whole = predict_campaign(raw, tmp_path / "whole", params=predict_params(doc, memory_mb=65536))
    assert all(o.ok for o in small + whole)
    for o in whole:
        a = json.loads((tmp_path / "small" / o.run_id / "results.json").read_text())["prediction"]
        b = json.loads((tmp_path / "whole" / o.run_id / "results.json").read_text())["prediction"]
        assert _numbers(a, b) == [], o.run_id


def test_a_long_record_spectrum_is_a_segment_mean_stated_as_such(sim_campaign, tmp_path):
    """Past spectrum.whole_record_max_s the spectra come from blocks: the Welch PSD and the
    dominant frequency are the whole record's; the amplitude spectrum is a segment mean, and says so."""
    from fieldtest.runner.run import process_run
    from fieldtest.stages.params import Params, PipelineParams, SpectrumParams

    out, _, results = sim_campaign
    params = Params(pipeline=PipelineParams(memory_mb=SMALL),
                    spectrum=SpectrumParams(whole_record_max_s=60.0, amplitude_segment_s=30.0))
    outcome = process_run(out.parent / "raw" / "PULSE", tmp_path, params=params)
    assert outcome.ok, outcome.errors
    got = json.loads((tmp_path / "PULSE" / "results.json").read_text())["spectra"]
    aligned, _ = read_table(out / "PULSE" / "sync" / "aligned.parquet")
    segments = aligned["valid"].size // int(30 * FS)  # whole 30 s segments; the remainder is left out
    for key, whole in results["PULSE"]["spectra"].items():
        assert got[key]["dominant_hz"] == pytest.approx(whole["dominant_hz"], rel=1e-9)
        assert got[key]["n_segments"] == whole["n_segments"]
        assert got[key]["amplitude_spectrum"] == f"mean of the amplitude spectra of {segments} segments of 30 s"
        assert whole["amplitude_spectrum"] == "whole record"
    roll = np.interp(np.arange(aligned["roll_deg"].size), *(lambda v: (np.flatnonzero(v), aligned["roll_deg"][v]))(
        aligned["valid"].astype(bool) & np.isfinite(aligned["roll_deg"])))
    psd, _ = read_table(tmp_path / "PULSE" / "spectrum" / "psd.parquet")
    want = welch_psd(roll, sfreq_hz=FS, segment_s=60.0).amplitude
    np.testing.assert_allclose(psd["roll"], want, rtol=0, atol=1e-12 * want.max())


def test_the_fit_in_chunks_is_statsmodels_ols_with_newey_west():
    import statsmodels.api as sm

    from fieldtest.core.models import MODELS
    from fieldtest.core.regression import andrews_lag, fit_model, fit_model_chunks

    rng = np.random.default_rng(5)
    n = 30_000
    roll, lateral = np.cumsum(rng.normal(size=n)) * 0.01, np.cumsum(rng.normal(size=n)) * 1e-4
    u = sp_signal.lfilter([1.0], [1.0, -0.95], rng.normal(size=n) * 0.01)  # AR(1) residuals
    D = 0.07 * roll + 4.0 * lateral + 0.01 + u
    spec, cols = MODELS["D3"], {"roll_deg": roll, "lateral_m": lateral}
    X = spec.design(cols)
    lag = andrews_lag(X, sm.OLS(D, X).fit().resid)
    ref = sm.OLS(D, X).fit(cov_type="HAC", cov_kwds={"maxlags": lag, "use_correction": True})  # n/(n−k)
    plain = sm.OLS(D, X).fit()
    whole = fit_model(spec, cols, D)
    chunked = fit_model_chunks(spec, lambda: (({k: v[a:a + 4000] for k, v in cols.items()}, D[a:a + 4000])
                                               for a in range(0, n, 4000)))
    for fit in (whole, chunked):
        assert fit.hac_maxlags == lag
        np.testing.assert_allclose(list(fit.coefficients.values()), ref.params, rtol=1e-9)
        np.testing.assert_allclose(list(fit.se.values()), ref.bse, rtol=1e-9)
        np.testing.assert_allclose([fit.ci95_ols[k] for k in spec.names], plain.conf_int(0.05), rtol=1e-9)
        assert fit.r2 == pytest.approx(plain.rsquared, rel=1e-9)
        np.testing.assert_allclose(fit.residual_quantiles, np.quantile(plain.resid, [0.025, 0.975]), rtol=1e-9)


def test_a_run_on_two_threads_gives_the_very_tables_and_results_of_one(tmp_path, monkeypatch):
    """Filter and sync's lag low-pass several columns at once when the run has cores to itself
    (and its blocks are long), one core fewer than it has (the writer thread takes one); the
    order of the results and every number stay those of one column at a time."""
    from synth import write_simple_run

    from fieldtest.runner.run import process_run
    from fieldtest.stages import blocked
    from fieldtest.stages.params import Params, ReportParams

    monkeypatch.setattr(blocked, "THREADED_ROWS", 0)  # a one-minute run's blocks are threaded too
    used = []
    real = blocked.column_threads
    monkeypatch.setattr(blocked, "column_threads", lambda threads: (used.append(threads), real(threads))[1])
    run = write_simple_run(tmp_path / "raw" / "R1", duration_s=60.0)
    params = Params(report=ReportParams(pdf=False))
    for cores in (1, 3):
        assert process_run(run, tmp_path / f"c{cores}", params=params, threads=cores).ok
    assert sorted(set(used)) == [1, 2]  # three cores: two column threads, and the writer's
    one, two = tmp_path / "c1" / "R1", tmp_path / "c3" / "R1"
    tables = sorted(p.relative_to(one) for p in one.glob("*/*.parquet"))
    assert len(tables) >= 6
    for table in tables:
        assert (two / table).read_bytes() == (one / table).read_bytes(), table
    a, b = (json.loads((d / "results.json").read_text()) for d in (one, two))
    assert {k: v for k, v in a.items() if k != "provenance"} == {k: v for k, v in b.items() if k != "provenance"}
