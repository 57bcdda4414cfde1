"""Pooling per-run coefficients across a campaign, and whether the runs agree."""

from __future__ import annotations

import numpy as np


def load_libraries() -> None:
    """Import the libraries :func:`pool` uses (statsmodels and, through it, pandas: most of a
    second), for a process that will pool soon and has time now."""
    import statsmodels.stats.meta_analysis  # noqa: F401


def pool(effects: np.ndarray, se: np.ndarray) -> dict:
    """Random-effects pooled estimate of one coefficient from per-run estimates and standard errors.

    The between-run variance τ² is Paule–Mandel's (statsmodels' ``combine_effects``, never
    negative); the interval is Hartung–Knapp–Sidik–Jonkman's: a t quantile with k − 1 degrees
    of freedom and the runs' weighted residual scale, never narrower than the plain
    random-effects interval (the usual safeguard when the runs scatter less than their own
    errors). With few runs that truly differ, the plain random-effects interval with a normal
    quantile covers far less than 95 %; this one holds its level (a test checks it on
    simulated campaigns). Cochran's Q tests whether the runs agree.

    Returns
    -------
    dict
        ``estimate``, ``ci95``, ``se`` (of the pooled estimate, HKSJ scale), ``method``,
        ``tau2`` (between-run variance), ``i2``, ``q``, ``p_homogeneity`` and ``agree``
        (p ≥ 0.05). With a single run, the run's own estimate and normal interval.
    """
    effects = np.asarray(effects, dtype=float)
    var = np.asarray(se, dtype=float) ** 2
    if effects.size == 1:
        half = 1.959963984540054 * float(np.sqrt(var[0]))
        return {"estimate": float(effects[0]), "ci95": [float(effects[0] - half), float(effects[0] + half)],
                "se": float(np.sqrt(var[0])), "method": "single run", "tau2": 0.0, "i2": 0.0, "q": 0.0,
                "p_homogeneity": None, "agree": None, "runs": 1}
    from scipy import stats
    from statsmodels.stats.meta_analysis import combine_effects

    with np.errstate(divide="ignore"):  # runs that agree exactly: Q = 0 and I² = 1 − 1/0, clipped to 0 below
        res = combine_effects(effects, var, method_re="iterated")
    sd = max(float(np.sqrt(res.var_hksj_re)), float(res.sd_eff_w_re))
    half = float(stats.t.isf(0.025, effects.size - 1)) * sd
    test = res.test_homogeneity()
    mean = float(res.mean_effect_re)
    return {
        "estimate": mean,
        "ci95": [mean - half, mean + half],
        "se": sd,
        "method": "random effects (Paule-Mandel), Hartung-Knapp-Sidik-Jonkman interval",
        "tau2": float(max(res.tau2, 0.0)),
        "i2": float(max(res.i2, 0.0)),
        "q": float(test.statistic),
        "p_homogeneity": float(test.pvalue),
        "agree": bool(test.pvalue >= 0.05),
        "runs": int(effects.size),
    }
