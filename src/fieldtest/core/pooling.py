"""Pooling per-run coefficients across a campaign, and whether the runs agree."""

from __future__ import annotations

import numpy as np


def pool(effects: np.ndarray, se: np.ndarray) -> dict:
    """Random-effects pooled estimate of one coefficient from per-run estimates and standard errors.

    Uses statsmodels' ``combine_effects`` (Paule–Mandel between-run variance). The interval
    is run-level: it widens with the spread between runs, not only with each run's own
    uncertainty. Cochran's Q tests whether the runs agree.

    Returns
    -------
    dict
        ``estimate``, ``ci95``, ``tau2`` (between-run variance), ``i2``, ``q``, ``p_homogeneity``
        and ``agree`` (p ≥ 0.05). With a single run, the run's own estimate and interval.
    """
    effects = np.asarray(effects, dtype=float)
    var = np.asarray(se, dtype=float) ** 2
    if effects.size == 1:
        half = 1.959963984540054 * float(np.sqrt(var[0]))
        return {"estimate": float(effects[0]), "ci95": [float(effects[0] - half), float(effects[0] + half)],
                "tau2": 0.0, "i2": 0.0, "q": 0.0, "p_homogeneity": None, "agree": None, "runs": 1}
    from statsmodels.stats.meta_analysis import combine_effects

    res = combine_effects(effects, var, method_re="iterated")
    row = res.summary_frame(alpha=0.05).loc["random effect"]
    test = res.test_homogeneity()
    return {
        "estimate": float(row["eff"]),
        "ci95": [float(row["ci_low"]), float(row["ci_upp"])],
        "tau2": float(max(res.tau2, 0.0)),
        "i2": float(max(res.i2, 0.0)),
        "q": float(test.statistic),
        "p_homogeneity": float(test.pvalue),
        "agree": bool(test.pvalue >= 0.05),
        "runs": int(effects.size),
    }
