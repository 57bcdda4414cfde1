"""Stages: each reads artefacts from the run's store, calls pure computation, writes artefacts."""
