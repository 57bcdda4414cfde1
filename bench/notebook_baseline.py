"""What a test engineer would write in a notebook for one run: the baseline of `make bench`.

pandas read_csv of both logs, posture interpolated onto the wheelset clock (no sync), a
zero-phase 2 Hz low-pass, the amplitude spectrum by FFT, the OLS fit D = C·roll + E·y + j,
and two PNG plots. No despiking, no gaps, no intervals, no PDF.

    python bench/notebook_baseline.py RUN_FOLDER OUT_FOLDER
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import statsmodels.api as sm  # noqa: E402
from scipy import signal  # noqa: E402


def main(run: Path, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    w = pd.read_csv(run / "wheelset.csv")
    p = pd.read_csv(run / "posture.csv")
    t = w["time_s"].to_numpy()
    fs = 1.0 / np.median(np.diff(t))
    lee, wind = w["P_right_kN"].to_numpy(), w["P_left_kN"].to_numpy()
    D = (lee - wind) / (lee + wind)
    roll = np.interp(t, p["time_s"], p["roll_deg"])
    lateral = np.interp(t, p["time_s"], p["lateral_mm"]) / 1000.0

    b, a = signal.butter(4, 2.0, fs=fs)
    D_f, roll_f, lat_f = (signal.filtfilt(b, a, x) for x in (D, roll, lateral))

    freq = np.fft.rfftfreq(t.size, 1 / fs)
    amp = {name: 2 * np.abs(np.fft.rfft(x - x.mean())) / x.size for name, x in (("roll", roll_f), ("D", D_f))}
    dominant = {name: freq[1:][np.argmax(a[1:])] for name, a in amp.items()}

    fit = sm.OLS(D_f, sm.add_constant(np.column_stack([roll_f, lat_f]))).fit()

    fig, axes = plt.subplots(3, 1, figsize=(7.2, 6), sharex=True)
    for ax, (label, x) in zip(axes, (("roll (deg)", roll_f), ("lateral (m)", lat_f), ("D", D_f)), strict=True):
        ax.plot(t, x, linewidth=0.5)
        ax.set_ylabel(label)
    fig.savefig(out / "time_histories.png", dpi=150)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(7.2, 3))
    band = freq <= 6.0
    for name, a in amp.items():
        ax.plot(freq[band], a[band], label=name, linewidth=0.7)
    ax.legend()
    fig.savefig(out / "spectra.png", dpi=150)
    plt.close(fig)
    print(f"C = {fit.params[1]:.5f} /deg, E = {fit.params[2]:.4f} /m, j = {fit.params[0]:.4f}; "
          f"dominant roll {dominant['roll']:.3f} Hz, D {dominant['D']:.3f} Hz")


if __name__ == "__main__":
    main(Path(sys.argv[1]), Path(sys.argv[2]))
