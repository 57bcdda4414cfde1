"""'Did you mean' hints, for channel names, signal names and config keys."""

from __future__ import annotations

import difflib
from collections.abc import Iterable


def did_you_mean(word: str, options: Iterable[str]) -> str:
    """A hint sentence naming the closest options, or a list of what is allowed."""
    options = sorted(set(map(str, options)))
    close = difflib.get_close_matches(word, options, n=3, cutoff=0.6)
    if close:
        return "Did you mean " + " or ".join(repr(c) for c in close) + "?"
    if len(options) <= 12:
        return "Expected one of: " + ", ".join(repr(o) for o in options) + "."
    return f"{len(options)} names are available; none is close."
