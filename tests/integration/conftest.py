"""Helpers for tests that run whole experiments as real processes."""

from __future__ import annotations

import contextlib
import io
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[2]


def run_cli(*args: str, timeout: float = 240) -> subprocess.CompletedProcess[str]:
    """`trackshift ARGS` in a child process, output captured; `trackshift up --transport inproc`
    in this process (:func:`up_here`)."""
    if args[:1] == ("up",) and "inproc" in args and args[args.index("inproc") - 1] == "--transport":
        return up_here(*args[1:])
    return subprocess.run(
        [sys.executable, "-m", "trackshift", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def up_here(*argv: str) -> subprocess.CompletedProcess[str]:
    """`trackshift up ARGV` called in this process, its output captured: for an in-process run,
    which needs no process of its own, so that a worker starts Python, imports torch and renders
    each track's floor once for all of its runs (an exception is the test's error)."""
    from trackshift.run import up

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = up.main(list(argv))
    return subprocess.CompletedProcess(["trackshift", "up", *argv], code, out.getvalue(),
                                       err.getvalue())  # fmt: skip


def load_results(run_dir: Path) -> dict[str, Any]:
    return json.loads((run_dir / "results.json").read_text())


def history_figures(results: dict[str, Any]) -> list[tuple[float, int, int]]:
    return [
        (s["history"]["sum_reward"], s["history"]["episodes"], s["history"]["steps"])
        for s in results["subtasks"]
    ]


@pytest.fixture
def tiny_up(tmp_path: Path):
    """Run `trackshift up` on a tiny budget; returns (completed process, run dir)."""

    def _run(*extra: str, name: str = "run", steps: int = 3000, evals: int = 500):
        run_dir = tmp_path / name
        proc = run_cli(  # in this process when ``extra`` asks for ``--transport inproc``
            "up", "--train-steps", str(steps), "--eval-steps", str(evals), "--out",
            str(run_dir), "--quiet", *extra,
        )  # fmt: skip
        return proc, run_dir

    return _run
