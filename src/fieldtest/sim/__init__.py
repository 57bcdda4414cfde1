"""The crosswind–vehicle simulator: wind, loads and half-vehicle dynamics (pure)."""
