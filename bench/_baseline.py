"""An earlier commit's source tree, for the benchmarks that compare with it."""

from __future__ import annotations

import subprocess
import tarfile
from pathlib import Path


def baseline_src(rev: str, root: Path) -> Path:
    """The ``src`` tree of commit ``rev``, unpacked under ``root`` with git archive (the repository is not touched)."""
    repo = Path(__file__).resolve().parent.parent
    archive = root / "baseline.tar"
    subprocess.run(["git", "-C", str(repo), "archive", "--format=tar", "-o", str(archive), rev, "src"], check=True)
    with tarfile.open(archive) as tar:
        tar.extractall(root / "baseline", filter="data")
    return root / "baseline" / "src"
