"""fieldtest: crosswind field tests of rail vehicles.

Calibrates the overturning coefficient ``D ≈ C·θ + E·y + j`` from an instrumented-wheelset
campaign, then estimates D from car-body posture alone (Liu et al., MSSP 142 (2020) 106743).
Importing the package is cheap: heavy libraries load inside the modules that need them.
"""

__version__ = "0.1.0"
