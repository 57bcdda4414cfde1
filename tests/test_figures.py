"""Figure layout: the fixed margins leave every label inside the figure and clear of the others.

Run figures are laid out with fixed margins (no layout engine measuring them on each draw),
so nothing else checks that a wide tick label still fits. These draw each figure with the
widest labels a run can give (a day's time axis, negative values of several digits, small
amplitudes) and look at where matplotlib put every piece of text. The campaign figure's left
margin is measured for its run ids, short, long and too long to be drawn whole.
"""

from __future__ import annotations

import itertools
from types import SimpleNamespace

import numpy as np
import pytest

from fieldtest.report import figures

DAY_S = 86_400.0


def _drawn_tick_labels(axis, limits):
    """The tick labels matplotlib draws: those of ticks inside the view limits."""
    lo, hi = sorted(limits)
    span = hi - lo
    return [t.label1 for t in axis.get_major_ticks() if lo - 1e-9 * span <= t.get_loc() <= hi + 1e-9 * span]


def _texts(fig):
    """Every visible, non-empty text of the figure with its extent in pixels."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    renderer = fig.canvas.get_renderer()
    fig.draw(renderer)
    out = []
    for ax in fig.axes:
        if not ax.get_visible():
            continue
        pieces = [*_drawn_tick_labels(ax.xaxis, ax.get_xlim()), *_drawn_tick_labels(ax.yaxis, ax.get_ylim()),
                  ax.xaxis.label, ax.yaxis.label, ax.title, ax._left_title, ax.xaxis.get_offset_text(),
                  ax.yaxis.get_offset_text()]
        for t in pieces:
            if t.get_visible() and t.get_text().strip():
                out.append((t.get_text(), t.get_window_extent(renderer)))
    return out, fig.bbox


@pytest.fixture
def drawn(monkeypatch):
    """Capture the matplotlib figure each figure function renders."""
    captured = []

    def keep(render):
        def wrapped(fig):
            captured.append(fig)
            return render(fig)
        return wrapped

    monkeypatch.setattr(figures, "to_svg", keep(figures.to_svg))
    monkeypatch.setattr(figures, "to_png", keep(figures.to_png))
    return captured


def _wide(n=20_000, *, t_end=DAY_S, scale=1.0, offset=0.0):
    t = np.linspace(0.0, t_end, n)
    rng = np.random.default_rng(3)
    return t, offset + scale * rng.standard_normal(n)


def _draw_all():
    series = {"roll": _wide(scale=4.0, offset=-6.0), "lateral": _wide(scale=0.08, offset=-0.1),
              "D": _wide(scale=0.4), "QP": _wide(scale=0.3, offset=0.5)}
    figures.time_histories(series, limit_D=0.8, limit_QP=0.8)
    freq = np.linspace(0.0, 6.0, 4000)
    amps = {k: np.abs(_wide(4000, scale=s)[1]) for k, s in
            (("roll", 0.5), ("lateral", 0.0004), ("D", 0.03), ("ay_bogie", 0.02), ("ay_wheelset", 0.01))}
    figures.spectra(freq, amps, {"roll": 0.41, "lateral": 1.825, "D": None}, {"roll": "deg", "lateral": "m"})
    t, x = _wide(2000, t_end=16.0)
    near = {"t_D": t + DAY_S - 20, "D": x, "t_roll": t + DAY_S - 20, "roll": -x}
    figures.alignment(near, near, center_s=DAY_S - 12, half_width_s=8.0)
    models = {k: _wide(scale=0.4, offset=-0.2) for k in ("D", "D3", "D2", "D1")}
    zoom = {k: (t + DAY_S - 20, x - 0.5) for k in ("D", "D3", "D2", "D1")}
    figures.fit_overlay(models, zoom)
    figures.peak_zooms([zoom, zoom, zoom], [DAY_S - 12.0] * 3)
    figures.scatter_and_residuals(x - 0.5, x - 0.49, _wide(scale=0.012))
    peaks = [{"time_s": DAY_S - 100.0 * i, "cerr_D3": -0.031, "cerr_D2": -0.0282, "cerr_D1": 0.0105}
             for i in range(1, 6)]
    figures.cerr_bars(peaks, ["D3", "D2", "D1"])
    curve = [SimpleNamespace(train_speed_kmh=v, critical_wind_ms=45.0 - v / 20) for v in range(160, 420, 20)]
    figures.cwc_figure(curve, vehicle_name="CRH380A (head car, 8-car set)", limit=0.8)


def _assert_laid_out(fig):
    texts, box = _texts(fig)
    assert texts
    for text, ext in texts:
        assert ext.x0 >= box.x0 - 0.5 and ext.x1 <= box.x1 + 0.5, f"{text!r} runs off the side: {ext}"
        assert ext.y0 >= box.y0 - 0.5 and ext.y1 <= box.y1 + 0.5, f"{text!r} runs off the top or bottom: {ext}"
    for (a, ea), (b, eb) in itertools.combinations(texts, 2):
        assert not ea.overlaps(eb), f"{a!r} overlaps {b!r}"


def test_every_label_of_every_run_figure_is_inside_the_figure_and_overlaps_no_other(drawn):
    _draw_all()
    assert len(drawn) == 8
    for fig in drawn:
        _assert_laid_out(fig)


def test_the_check_sees_a_margin_too_narrow_for_the_labels(drawn, monkeypatch):
    """The test above can fail: with half the left margin, the y labels run off or into the tick labels."""
    monkeypatch.setitem(figures.MARGINS_IN, "left", figures.MARGINS_IN["left"] / 2)
    figures.time_histories({k: _wide(scale=0.08, offset=-0.1) for k in ("roll", "lateral", "D")},
                           limit_D=0.8, limit_QP=0.8)
    texts, box = _texts(drawn[0])
    off_side = [t for t, e in texts if e.x0 < box.x0 - 0.5]
    clashes = [(a, b) for (a, ea), (b, eb) in itertools.combinations(texts, 2) if ea.overlaps(eb)]
    assert off_side or clashes


def _campaign_rows(names):
    rng = np.random.default_rng(7)
    rows = []
    for name in names:
        c, e = 0.1 + 0.01 * rng.standard_normal(), -12.5 + rng.standard_normal()  # negative E: wide tick labels
        rows.append({"run_id": name, "fits": {"D3": {"C_per_deg": c, "E_per_m": e, "ci95": {
            "C_per_deg": [c - 0.004, c + 0.004], "E_per_m": [e - 0.7, e + 0.7]}}}})
    rows.append({"run_id": "FAILED_RUN", "fits": {}})  # a run without a fit gets no row
    return rows


@pytest.mark.parametrize(("names", "shown"), [
    ([f"R{i:02d}" for i in range(8)], None),
    ([f"2016-05-12_field_{i}_{'m' * (3 * i)}" for i in range(6)], None),
    (["R1", "a-run-id-far-too-long-to-be-drawn-whole-beside-two-panels-on-one-page-of-this-width"], "shortened"),
])
def test_the_campaign_figure_labels_its_rows_with_the_run_ids_once_and_fits_them(drawn, names, shown):
    pooled = {"C_per_deg": {"estimate": 0.1, "ci95": [0.095, 0.105]},
              "E_per_m": {"estimate": -12.5, "ci95": [-13.0, -12.0]}}
    figures.campaign_coefficients(_campaign_rows(names), pooled)
    (fig,) = drawn
    assert fig.get_layout_engine() is None  # margins measured, not found by a layout engine's extra draw
    labels = [t.get_text() for t in fig.axes[0].get_yticklabels()]  # the first run at the top
    assert fig.axes[0].get_ylim()[0] > fig.axes[0].get_ylim()[1]
    if shown is None:
        assert labels == names
    else:  # the long id's start and end, an ellipsis between, and no wider than the limit
        assert labels[0] == names[0] and labels[1] != names[1]
        head, tail = labels[1].split("…")
        assert names[1].startswith(head) and names[1].endswith(tail) and len(head) > 10 and len(tail) > 10
        assert figures.text_width_in([labels[1]], 7) <= figures.NAME_MAX_IN
    assert not fig.axes[1].yaxis.get_tick_params()["labelleft"]  # the rows are named once, at the left
    _assert_laid_out(fig)
