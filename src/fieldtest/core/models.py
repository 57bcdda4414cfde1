"""The regression models of Table 2: D3, D2 and D1, their regressors and coefficient names."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ModelSpec:
    """A model: its regressors (internal column names) and the coefficient name of each."""

    name: str
    regressors: tuple[str, ...]
    coefficients: tuple[str, ...]

    @property
    def names(self) -> tuple[str, ...]:
        """Coefficient names including the intercept ``j``, in design-matrix order."""
        return (*self.coefficients, "j")

    def design(self, columns: dict[str, np.ndarray]) -> np.ndarray:
        """Design matrix ``[x1, x2, ..., 1]`` from a mapping of column name to samples."""
        x = [np.asarray(columns[r], dtype=float) for r in self.regressors]
        return np.column_stack([*x, np.ones_like(x[0])])

    def predict(self, columns: dict[str, np.ndarray], coefficients: dict[str, float]) -> np.ndarray:
        """D predicted by this model with ``coefficients`` (keyed by coefficient name)."""
        # term by term, not as a matrix product: each sample's value is then the same whichever
        # block of the record it is computed in (BLAS sums in an order that depends on the block)
        out = np.full(np.shape(columns[self.regressors[0]]), coefficients["j"], dtype=float)
        for r, c in zip(self.regressors, self.coefficients, strict=True):
            out += coefficients[c] * np.asarray(columns[r], dtype=float)
        return out


MODELS: dict[str, ModelSpec] = {
    "D3": ModelSpec("D3", ("roll_deg", "lateral_m"), ("C_per_deg", "E_per_m")),
    "D2": ModelSpec("D2", ("roll_deg", "lateral_m", "ay_bogie_mps2"), ("C_per_deg", "E_per_m", "H_per_ms2")),
    "D1": ModelSpec("D1", ("roll_deg", "lateral_m", "ay_bogie_mps2", "ay_wheelset_mps2"),
                    ("C_per_deg", "E_per_m", "H_per_ms2", "I_per_ms2")),
}


def least_squares(spec: ModelSpec, columns: dict[str, np.ndarray], D: np.ndarray) -> dict[str, float]:
    """Plain least-squares coefficients of ``spec`` (used for ground truth on clean signals)."""
    beta, *_ = np.linalg.lstsq(spec.design(columns), np.asarray(D, dtype=float), rcond=None)
    return dict(zip(spec.names, map(float, beta), strict=True))
