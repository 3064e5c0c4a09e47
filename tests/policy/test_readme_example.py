"""The README's "Use a trained policy" example, run as printed against a small finished run."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.policy.runs import make_tiny_run
from tests.readme import python_blocks

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.timeout(180)
def test_the_readme_policy_example_runs(tmp_path: Path) -> None:
    example = python_blocks("## Use a trained policy")[0]
    assert 'load_policy("runs/demo")' in example  # the run directory made below
    make_tiny_run(tmp_path / "runs" / "demo")
    # The example as printed, then a check of what it left behind.
    check = (
        "\nassert terminated or truncated\n"
        "assert isinstance(policy.act(obs), int)\n"
        "print('steps', info['episode_step'], policy.version)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run(
        [sys.executable, "-c", example + check],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=150,
        env=env,
    )
    assert out.returncode == 0, out.stderr
    steps, version = out.stdout.split()[1:]
    assert int(steps) >= 1 and version == "1"
