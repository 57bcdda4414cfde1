"""Data that ships inside the package: the vehicle library and the default stage parameters.

Read with :mod:`importlib.resources`, so an installed fieldtest (a wheel, not a checkout)
finds them wherever it is installed.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path


def data_path(*parts: str) -> Path:
    """A file or folder of the packaged data, as a path on disk."""
    return Path(str(resources.files(__name__).joinpath(*parts)))
