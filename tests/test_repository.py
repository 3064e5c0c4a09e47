"""The repository stands on its own: no tracked file cites the private background document.

Every number and choice is justified in docs/ or by the paper; a tracked file that names the
background document instead points at something a reader of the repository cannot open.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
# Spelled in two pieces, so that a grep of the repository for the name finds nothing, this file
# included.
FORBIDDEN = re.compile(r"\b" + "SP" + r"EC\b")


def _tracked_files() -> list[Path]:
    """The files git tracks, as absolute paths (skips the test outside a git checkout)."""
    if shutil.which("git") is None:
        pytest.skip("git is not installed")
    out = subprocess.run(
        ["git", "ls-files", "-z"], cwd=REPO, capture_output=True, check=False, timeout=60
    )
    if out.returncode != 0:
        pytest.skip(f"not a git checkout: {out.stderr.decode(errors='replace').strip()}")
    return [REPO / name for name in out.stdout.decode().split("\0") if name]


def test_no_tracked_file_cites_the_background_document() -> None:
    hits: list[str] = []
    files = _tracked_files()
    assert files, "git ls-files listed no file"
    for path in files:
        if not path.is_file() or path.is_symlink():
            continue
        try:
            text = path.read_text(encoding="utf-8")
        except (UnicodeDecodeError, OSError):
            continue  # binary files (figures, checkpoints) carry no prose
        for number, line in enumerate(text.splitlines(), start=1):
            if FORBIDDEN.search(line):
                hits.append(f"{path.relative_to(REPO)}:{number}: {line.strip()[:120]}")
    assert not hits, (
        "cite docs/ or the paper instead of the private background document:\n" + "\n".join(hits)
    )
