"""Parameters of every stage, validated. Each stage reads only its own section."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class IngestParams(_Section):
    nominal_rate_hz: float = Field(260.0, gt=0, description="rate both systems were set to")
    rate_tolerance: float = Field(0.01, gt=0, description="relative deviation of the measured rate that warns")
    gap_factor: float = Field(1.5, gt=1, description="a step this many times the median step is a gap")


class Params(_Section):
    """All stage parameters. Sections are named after their stage."""

    ingest: IngestParams = IngestParams()
