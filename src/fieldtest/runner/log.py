"""The campaign log: ``OUT/fieldtest.log``, one timestamped line per event, appended."""

from __future__ import annotations

import datetime as dt
from pathlib import Path

LOG_FILE = "fieldtest.log"


class CampaignLog:
    """Append-only log of one campaign output folder."""

    def __init__(self, out: Path) -> None:
        out.mkdir(parents=True, exist_ok=True)
        self._fh = (out / LOG_FILE).open("a", encoding="utf-8")

    def write(self, line: str) -> None:
        self._fh.write(f"{dt.datetime.now(dt.UTC).isoformat(timespec='seconds')} {line}\n")
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()


def outcome_line(o) -> str:
    """One line for a finished run."""
    first = f" {o.errors[0]['stage']}: {o.errors[0]['message']}" if o.errors else ""
    state = "unchanged" if o.ok and not o.ran else o.status
    return (f"run {o.run_id} {state} ran={','.join(o.ran) or '-'} skipped={','.join(o.skipped) or '-'} "
            f"{o.seconds:.2f}s{first}")
