"""Figures for the reports, drawn with matplotlib's object API (no pyplot, no display).

Each figure is drawn once and returned as an :class:`~fieldtest.report.document.Image` that
both reports embed. Figures of few points are SVG: vector, deterministic (fixed hash salt,
no date), with text kept as text, so they are small, sharp and searchable. The scatter plot,
thousands of markers, is a PNG at print resolution. Long records are drawn through min/max
envelopes, which keep every peak.
"""

from __future__ import annotations

import io

import numpy as np

from fieldtest.core.envelope import minmax_envelope
from fieldtest.report.document import Image

WIDTH_IN = 7.2
PRINT_DPI = 200
_RC = {"svg.hashsalt": "fieldtest", "svg.fonttype": "none", "font.size": 9, "font.family": "DejaVu Sans"}
COLORS = {"D": "#1f3b73", "roll": "#b5441b", "lateral": "#2a7f62", "D3": "#e08a00", "D2": "#7a4fbf",
          "D1": "#4aa3c9", "limit": "#c0392b", "QP": "#6b6b6b"}


#: Margins of the fixed layout, in inches: room for a y label with tick labels of up to six
#: characters on the left, for half of a five-digit time tick at the right (a day in seconds),
#: for the x label with its tick labels at the bottom and for a panel title at the top; and
#: the gaps between panels. Run figures keep to numeric ticks, whose width this bounds, so
#: they are laid out once here rather than measured by a layout engine on every draw.
MARGINS_IN = {"left": 0.72, "right": 0.25, "top": 0.28, "bottom": 0.46, "hgap": 0.5, "wgap": 0.62}


def _figure(height_in: float, nrows: int = 1, ncols: int = 1, sharex: bool = False, **margins: float):
    """A figure of ``nrows`` × ``ncols`` panels, the full report width, laid out with fixed margins.

    :data:`MARGINS_IN`, any of them overridden by ``margins``: for panels with numeric ticks,
    or with a margin measured for tick labels that are names (run ids, :func:`text_width_in`).
    No layout engine measures the labels on an extra draw of each figure.
    """
    import matplotlib
    from matplotlib.figure import Figure

    m = {**MARGINS_IN, **margins}
    hgap = 0.18 if sharex else m["hgap"]  # shared x: only the bottom panel has tick labels
    inner_w = (WIDTH_IN - m["left"] - m["right"] - (ncols - 1) * m["wgap"]) / ncols
    inner_h = (height_in - m["top"] - m["bottom"] - (nrows - 1) * hgap) / nrows
    grid = {"left": m["left"] / WIDTH_IN, "right": 1 - m["right"] / WIDTH_IN,
            "bottom": m["bottom"] / height_in, "top": 1 - m["top"] / height_in,
            "wspace": m["wgap"] / inner_w, "hspace": hgap / inner_h}
    fig = Figure(figsize=(WIDTH_IN, height_in))
    # titles at the top edge: nothing is drawn above a panel, so matplotlib need not measure
    # every tick label at each draw to find room for them
    with matplotlib.rc_context({"axes.titley": 1.0}):
        axes = fig.subplots(nrows, ncols, sharex=sharex, squeeze=False, gridspec_kw=grid)
    for ax in axes.flat:
        ax.grid(True, alpha=0.3, linewidth=0.5)
        ax.tick_params(labelsize=8)
    return fig, axes


def to_svg(fig) -> Image:
    """Render as SVG, deterministically: for figures of few points."""
    import matplotlib

    buf = io.BytesIO()
    with matplotlib.rc_context(_RC):
        fig.savefig(buf, format="svg", metadata={"Date": None})
    return Image("svg", buf.getvalue())


def to_png(fig) -> Image:
    """Render as PNG at print resolution: for figures of many points, which SVG would make slow."""
    import matplotlib

    buf = io.BytesIO()
    with matplotlib.rc_context(_RC):
        fig.savefig(buf, format="png", dpi=PRINT_DPI, metadata={"Software": None})
    return Image("png", buf.getvalue())


ENVELOPE_BINS = 800  # a 7.2 in figure is about 1,000 px wide at print resolution


def _line(ax, t, x, **kw):
    tt, xx = minmax_envelope(t, x, n_bins=ENVELOPE_BINS)
    ax.plot(tt, xx, linewidth=0.7, **kw)


def alignment(before: dict, after: dict, *, center_s: float, half_width_s: float = 8.0) -> Image:
    """D and roll around ``center_s``: on their own clocks, then on the common grid after sync."""
    fig, axes = _figure(3.0, 2, 1)
    for ax, data, title in ((axes[0, 0], before, "before: each on its own clock"),
                            (axes[1, 0], after, "after: posture mapped onto the wheelset clock")):
        for key, label in (("D", "D"), ("roll", "roll")):
            t, x = data[f"t_{key}"], data[key]
            win = (t >= center_s - half_width_s) & (t <= center_s + half_width_s)
            if win.sum() < 2:
                continue
            xs = x[win]
            ax.plot(t[win], (xs - np.nanmean(xs)) / (np.nanstd(xs) or 1.0), linewidth=0.9, color=COLORS[key],
                    label=label)
        ax.set_title(title, fontsize=9, loc="left")
        ax.set_ylabel("normalised", fontsize=8)
        ax.set_xlim(center_s - half_width_s, center_s + half_width_s)
    axes[1, 0].set_xlabel("time (s)", fontsize=8)
    axes[0, 0].legend(fontsize=7, loc="upper right", ncols=2)
    return to_svg(fig)


def time_histories(series: dict[str, tuple[np.ndarray, np.ndarray]], *, limit_D: float, limit_QP: float) -> Image:
    """Roll, lateral, D with ±limit, and Q/P when present (the paper's Figs. 5, 14, 21); each ``(t, x)``."""
    panels = [("roll", "roll (deg)"), ("lateral", "lateral (mm)"), ("D", "D")]
    if "QP" in series:
        panels.append(("QP", "Q/P"))
    fig, axes = _figure(1.5 * len(panels) + 0.4, len(panels), 1, sharex=True)
    for ax, (key, label) in zip(axes[:, 0], panels, strict=True):
        t, y = series[key]
        _line(ax, t, y * (1000.0 if key == "lateral" else 1.0), color=COLORS[key])
        ax.set_ylabel(label, fontsize=8)
        limit = {"D": limit_D, "QP": limit_QP}.get(key)
        if limit is not None:
            for sign in (1, -1) if key == "D" else (1,):
                ax.axhline(sign * limit, color=COLORS["limit"], linewidth=0.8, linestyle="--")
    axes[-1, 0].set_xlabel("time on the wheelset clock (s)", fontsize=8)
    return to_svg(fig)


def spectra(freq: np.ndarray, amps: dict[str, np.ndarray], dominant: dict[str, float | None], units: dict[str, str],
            *, fmax_hz: float = 6.0) -> Image:
    """Amplitude spectra with the dominant frequency marked (Figs. 6, 16, 17)."""
    keys = list(amps)
    ncols = 2
    nrows = (len(keys) + 1) // 2
    fig, axes = _figure(1.7 * nrows + 0.3, nrows, ncols)
    band = freq <= fmax_hz
    for ax, key in zip(axes.flat, keys, strict=False):
        # an hour's spectrum has ~20,000 bins below fmax: the envelope keeps every peak's height
        _line(ax, freq[band], amps[key][band], color=COLORS.get(key, "#333333"))
        f0 = dominant.get(key)
        if f0 is not None:
            ax.axvline(f0, color=COLORS["limit"], linewidth=0.8, linestyle=":")
            ax.annotate(f"{f0:.3f} Hz", (f0, 0.92), xycoords=("data", "axes fraction"), fontsize=7,
                        xytext=(3, 0), textcoords="offset points", color=COLORS["limit"])
        ax.set_title(f"{key} ({units.get(key, '')})", fontsize=8, loc="left")
    for ax in list(axes.flat)[len(keys):]:
        ax.set_visible(False)
    for ax in axes[-1, :]:
        ax.set_xlabel("frequency (Hz)", fontsize=8)
    return to_svg(fig)


def _models(ax, series: dict[str, tuple[np.ndarray, np.ndarray]], draw) -> None:
    """Measured D and the models that are there, each ``(t, x)``."""
    draw(ax, *series["D"], color=COLORS["D"], label="measured D")
    for name in ("D3", "D2", "D1"):
        if name in series:
            draw(ax, *series[name], color=COLORS[name], label=name, alpha=0.85)


def _plain(ax, t, y, **kw):
    ax.plot(t, y, linewidth=0.9, **kw)


def fit_overlay(whole: dict[str, tuple[np.ndarray, np.ndarray]], zoom: dict[str, tuple[np.ndarray, np.ndarray]]
                ) -> Image:
    """Measured D overlaid with D1, D2 and D3 (Figs. 18, 22): the whole run (usually envelopes) and
    around the largest |D|. Each series is ``(t, x)``."""
    fig, axes = _figure(4.4, 2, 1)
    _models(axes[0, 0], whole, _line)
    _models(axes[1, 0], zoom, _plain)
    for ax in axes[:, 0]:
        ax.set_ylabel("D", fontsize=8)
    axes[1, 0].set_xlabel("time on the wheelset clock (s)", fontsize=8)
    axes[0, 0].legend(fontsize=7, ncols=4, loc="upper right")
    return to_svg(fig)


def peak_zooms(windows: list[dict[str, tuple[np.ndarray, np.ndarray]]], times_s: list[float]) -> Image:
    """Measured D and the models around each of the largest peaks (dotted), one panel per peak."""
    fig, axes = _figure(2.3, 1, len(windows))
    for i, (ax, series, t0) in enumerate(zip(axes[0, :], windows, times_s, strict=True), 1):
        # seconds from the peak: a day's run has times of five digits, too wide for three panels
        _models(ax, {k: (t - t0, x) for k, (t, x) in series.items()}, _plain)
        ax.axvline(0.0, color=COLORS["limit"], linewidth=0.8, linestyle=":")
        ax.set_title(f"P{i} at {t0:.1f} s", fontsize=8, loc="left")
        ax.set_xlabel("s from the peak", fontsize=8)
    axes[0, 0].set_ylabel("D", fontsize=8)
    axes[0, 0].legend(fontsize=6, loc="best")
    return to_svg(fig)


def scatter_and_residuals(D: np.ndarray, D3: np.ndarray, residual: tuple[np.ndarray, np.ndarray]) -> Image:
    """D against D3 (at most a few thousand of the samples), and the residual D − D3 against time."""
    fig, axes = _figure(2.8, 1, 2)
    ax = axes[0, 0]
    ax.plot(D3, D, ".", markersize=1.5, color=COLORS["D"], alpha=0.5)
    lo, hi = np.nanmin(D), np.nanmax(D)
    ax.plot([lo, hi], [lo, hi], color=COLORS["limit"], linewidth=0.8)
    ax.set_xlabel("D3", fontsize=8)
    ax.set_ylabel("measured D", fontsize=8)
    ax.set_title("D against D3", fontsize=8, loc="left")
    ax = axes[0, 1]
    _line(ax, *residual, color="#444444")
    ax.set_xlabel("time (s)", fontsize=8)
    ax.set_ylabel("D − D3", fontsize=8)
    ax.set_title("residuals", fontsize=8, loc="left")
    return to_png(fig)


def cerr_bars(peaks: list[dict], models: list[str]) -> Image:
    """CerrD of each model at each peak (Fig. 19)."""
    fig, axes = _figure(2.4, bottom=0.62)  # two-line peak labels
    ax = axes[0, 0]
    width = 0.8 / max(1, len(models))
    x = np.arange(len(peaks))
    for k, name in enumerate(models):
        vals = [p.get(f"cerr_{name}", np.nan) for p in peaks]
        ax.bar(x + (k - (len(models) - 1) / 2) * width, vals, width, label=name, color=COLORS[name])
    ax.axhline(0, color="#333333", linewidth=0.6)
    ax.set_xticks(x, [f"P{i + 1}\n{p['time_s']:.1f} s" for i, p in enumerate(peaks)], fontsize=7)
    ax.set_ylabel("CerrD", fontsize=8)
    ax.legend(fontsize=7, ncols=3)
    return to_svg(fig)


def text_width_in(texts: list[str], fontsize: float) -> float:
    """The width of the widest of ``texts`` as the figures set it (DejaVu Sans at ``fontsize``), in inches."""
    from matplotlib.font_manager import FontProperties
    from matplotlib.textpath import text_to_path

    prop = FontProperties(family=_RC["font.family"], size=fontsize)
    return max((text_to_path.get_text_width_height_descent(t, prop, ismath=False)[0] for t in texts),
               default=0.0) / 72.0


#: The widest a run id is drawn (inches, at the figure's 7 pt: about 60 characters); a longer
#: one is shortened in its middle, with an ellipsis. The campaign report's table has it whole.
NAME_MAX_IN = 3.0
#: What a y tick label needs beside its width: the tick and its pad (3.5 + 3.5 pt), and a little air.
_TICK_ROOM_IN = 0.15
#: A renderer's hinting sets text up to about 3 % wider than its outlines measure.
_HINTED = 1.05


def _fit_name(name: str, max_in: float, fontsize: float) -> str:
    """``name``, or as much of its start and its end as fits in ``max_in`` with an ellipsis between."""
    if text_width_in([name], fontsize) <= max_in:
        return name
    keep = len(name) - 1
    while keep > 2:
        short = f"{name[: (keep + 1) // 2]}…{name[len(name) - keep // 2:]}"
        if text_width_in([short], fontsize) <= max_in:
            return short
        keep -= 1
    return name[:2] + "…"


def campaign_coefficients(rows: list[dict], pooled: dict | None) -> Image:
    """Each run's C and E with its 95 % interval, and the pooled value as a band.

    The run ids label the rows once, at the left: the panels share their rows. The left
    margin is measured for the widest id, so no layout engine has to measure the labels on
    an extra draw.
    """
    from matplotlib.ticker import MaxNLocator

    fitted = [(r["run_id"], r["fits"]["D3"]) for r in rows if (r.get("fits") or {}).get("D3")]
    names = [_fit_name(name, NAME_MAX_IN, 7) for name, _ in fitted]
    # at least room for half of an x tick label of six characters at the left edge of the panel
    left_in = max(_HINTED * text_width_in(names, 7) + _TICK_ROOM_IN, 0.35)
    fig, axes = _figure(2.6, 1, 2, left=left_in, wgap=0.45, top=0.15)  # wgap: two half tick labels
    left, right = axes[0, 0], axes[0, 1]
    right.sharey(left)
    right.tick_params(labelleft=False)
    y = np.arange(len(names))
    for ax, key, label in ((left, "C_per_deg", "C (1/deg)"), (right, "E_per_m", "E (1/m)")):
        est = [fit[key] for _, fit in fitted]
        lo = [fit[key] - fit["ci95"][key][0] for _, fit in fitted]
        hi = [fit["ci95"][key][1] - fit[key] for _, fit in fitted]
        ax.errorbar(est, y, xerr=[lo, hi], fmt="o", color=COLORS["D"], markersize=4, capsize=3)
        if pooled and key in pooled:
            p = pooled[key]
            ax.axvspan(p["ci95"][0], p["ci95"][1], color=COLORS["D3"], alpha=0.2)
            ax.axvline(p["estimate"], color=COLORS["D3"], linewidth=1.0)
        ax.set_xlabel(label, fontsize=8)
        ax.xaxis.set_major_locator(MaxNLocator(5))
    left.set_yticks(y, names, fontsize=7)
    left.invert_yaxis()  # the first run at the top (the axes share it)
    return to_svg(fig)


def cwc_figure(points, *, vehicle_name: str, limit: float) -> Image:
    """Critical wind speed against train speed."""
    fig, axes = _figure(3.4)
    ax = axes[0, 0]
    xs = [p.train_speed_kmh for p in points if p.critical_wind_ms is not None]
    ys = [p.critical_wind_ms for p in points if p.critical_wind_ms is not None]
    ax.plot(xs, ys, "o-", color=COLORS["D"])
    ax.set_xlabel("train speed (km/h)", fontsize=8)
    ax.set_ylabel("critical gust speed (m/s)", fontsize=8)
    ax.set_title(f"Characteristic wind curve, {vehicle_name}, |D| = {limit:g}", fontsize=9, loc="left")
    return to_svg(fig)
