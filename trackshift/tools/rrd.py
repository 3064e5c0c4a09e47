"""Rerun recording files (``.rrd``) read back: what one holds, whether it verifies, and a killed
run's file repaired (``rerun rrd merge``). The evaluator writes them
(`services.evaluator.recording.RunRecorder`); `trackshift view` and the tests read them.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class RecordingContents:
    """What a ``.rrd`` file holds, per entity (paths without the leading ``/``)."""

    application_id: str
    """The recording's application id."""
    recording_id: str
    """The recording id (the run id for a `RunRecorder` file)."""
    rows: dict[str, int]
    """Number of temporal rows per entity (static data excluded)."""
    static: frozenset[str]
    """Entities that have static data (styles, image formats, tracks, histograms)."""
    timelines: dict[str, frozenset[str]]
    """Timelines each entity's temporal rows are indexed by."""
    blueprints: int
    """Number of blueprint stores in the file."""


def read_contents(path: Path) -> RecordingContents:
    """Read a recording's first recording store and count its rows per entity.

    :param path: a ``.rrd`` file; one without a footer (a killed run) is read by a full scan,
        one with a partial last message raises (use `repair_recording` first).
    """
    import warnings

    from rerun.chunk import RrdReader

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "no footer" is expected for a killed run's file
        reader = RrdReader(Path(path))
        recordings = reader.recordings()
        if not recordings:
            raise ValueError(f"{path}: no recording store in this file")
        rows: dict[str, int] = {}
        static: set[str] = set()
        timelines: dict[str, set[str]] = {}
        for chunk in reader.stream(store=recordings[0]):
            entity = chunk.entity_path.lstrip("/")
            if chunk.is_static:
                static.add(entity)
                continue
            rows[entity] = rows.get(entity, 0) + chunk.num_rows
            timelines.setdefault(entity, set()).update(chunk.timeline_names)
        blueprints = len(reader.blueprints())
    return RecordingContents(
        application_id=recordings[0].application_id,
        recording_id=recordings[0].recording_id,
        rows=rows,
        static=frozenset(static),
        timelines={k: frozenset(v) for k, v in timelines.items()},
        blueprints=blueprints,
    )


def rerun_executable() -> Path:
    """The ``rerun`` CLI/viewer binary shipped in the rerun-sdk wheel (falls back to PATH)."""
    override = os.environ.get("RERUN_CLI_PATH")
    if override:
        return Path(override)
    try:
        import rerun_cli  # type: ignore[import-untyped]

        bundled = Path(rerun_cli.__file__).parent / "rerun"
        if bundled.exists():
            return bundled
    except ImportError:
        pass
    for candidate in (Path(sys.executable).parent / "rerun", shutil.which("rerun")):
        if candidate and Path(candidate).exists():
            return Path(candidate)
    raise FileNotFoundError("no rerun executable found (install rerun-sdk into this environment)")


def verify_recording(path: Path, *, check_footers: bool = True) -> tuple[bool, str]:
    """Run ``rerun rrd verify`` on a file.

    :param path: the ``.rrd`` file.
    :param check_footers: also require the RRD footer (absent in a killed run's file).
    :returns: (passed, the tool's combined output).
    """
    cmd = [
        str(rerun_executable()),
        "rrd",
        "verify",
        f"--check-footers={str(check_footers).lower()}",
    ]
    proc = subprocess.run(
        [*cmd, str(path)], capture_output=True, text=True, timeout=120, check=False
    )
    return proc.returncode == 0, (proc.stdout + proc.stderr).strip()


def repair_recording(path: Path, out: Path | None = None) -> Path:
    """Rewrite a recording with a footer, keeping every complete message (``rerun rrd merge``).

    Only for a file no process is writing any more (a killed run's): the repaired copy replaces
    ``path`` atomically unless ``out`` is given.

    :param path: the ``.rrd`` file to repair.
    :param out: where to write the repaired file; default: replace ``path``.
    :returns: the repaired file's path.
    """
    path = Path(path)
    target = Path(out) if out is not None else path
    tmp = target.with_name(f".{target.name}.repair.tmp")
    cmd = [
        str(rerun_executable()),
        "rrd",
        "merge",
        "--continue-on-error",
        str(path),
        "-o",
        str(tmp),
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, check=False)
    if proc.returncode != 0 or not tmp.exists():
        tmp.unlink(missing_ok=True)
        raise RuntimeError(f"rerun rrd merge could not repair {path}: {proc.stderr.strip()[-500:]}")
    os.replace(tmp, target)
    return target
