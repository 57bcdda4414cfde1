"""fieldtest: crosswind field tests of rail vehicles.

Calibrates the overturning coefficient ``D ≈ C·θ + E·y + j`` from an instrumented-wheelset
campaign, then estimates D from car-body posture alone (Liu et al., MSSP 142 (2020) 106743).
Importing the package is cheap: heavy libraries load inside the modules that need them.

For notebooks::

    import fieldtest
    fieldtest.process("data/raw/sample", "reports/sample")
    campaign = fieldtest.open("reports/sample")
"""

from __future__ import annotations

from typing import TYPE_CHECKING

__version__ = "0.1.0"
__all__ = ["Campaign", "Run", "__version__", "open", "process"]

if TYPE_CHECKING:
    from fieldtest.api import Campaign, Run, open, process


def __getattr__(name: str):
    # the API loads on first use, so that `import fieldtest` (and the CLI's --help) stays fast
    if name in ("process", "open", "Campaign", "Run"):
        import importlib

        # imported by name: the API sits above every layer, and the root package below them all
        return getattr(importlib.import_module("fieldtest.api"), name)
    raise AttributeError(f"module 'fieldtest' has no attribute {name!r}")
