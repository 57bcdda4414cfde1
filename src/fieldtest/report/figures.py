"""Figures, drawn with matplotlib's object API on the Agg backend (no display, thread-safe)."""

from __future__ import annotations

import io


def _figure(width_in: float = 7.0, height_in: float = 3.2):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), layout="constrained")
    return fig, fig.add_subplot()


def to_bytes(fig, fmt: str = "svg") -> bytes:
    """Render a figure to SVG (vector, deterministic) or PNG bytes."""
    buf = io.BytesIO()
    metadata = {"Date": None} if fmt == "svg" else {}
    fig.savefig(buf, format=fmt, metadata=metadata, dpi=150)
    return buf.getvalue()


def cwc_figure(points, *, vehicle_name: str, limit: float):
    """Critical wind speed against train speed."""
    fig, ax = _figure(6.5, 3.6)
    xs = [p.train_speed_kmh for p in points if p.critical_wind_ms is not None]
    ys = [p.critical_wind_ms for p in points if p.critical_wind_ms is not None]
    ax.plot(xs, ys, "o-", color="C0")
    ax.set_xlabel("train speed (km/h)")
    ax.set_ylabel("critical gust speed (m/s)")
    ax.set_title(f"Characteristic wind curve, {vehicle_name}, |D| = {limit:g}")
    ax.grid(True, alpha=0.3)
    return fig
