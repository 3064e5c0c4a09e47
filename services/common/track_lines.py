"""Track centre lines in the run directory: the simulator writes each scheduled track's line, the
evaluator's recording draws it in the top-down views.

The evaluator may not load tracks itself (track files are the simulator's), so the simulator
leaves the dense centre polyline it renders as ``RUN_DIR/tracks/<file>.json``::

    {"track": "zero", "points": [[x, y], ...]}   (metres)

A file read back is data: parsed as JSON and checked (shape, finite numbers, its track name),
never trusted. A run whose evaluator has another run directory than its simulator finds no file:
its views show no track.
"""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path
from typing import TYPE_CHECKING, Any

from services.common.files import atomic_write_bytes

# numpy is imported where it is used: `trackshift/run/rundir.py` (read by the report and `view`)
# takes TRACKS_DIR from here without paying for it.
if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray

TRACKS_DIR = "tracks"
"""The run directory's folder of centre lines."""

MAX_POINTS = 100_000
"""Most points a line file may hold (the simulator's own limit on a track)."""

MAX_FILE_BYTES = 16 * 1024 * 1024
"""Largest line file read back."""

_PLAIN_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]*")


def line_path(run_dir: Path, track: str) -> Path:
    """Where a track's line lives: ``tracks/<track>.json`` for a plain name; a path or another
    name is turned into a safe file name with a digest of the name (two names never share one).

    :param run_dir: the run directory.
    :param track: the track as the schedule names it (a name, or a path to a track file).
    """
    if _PLAIN_NAME.fullmatch(track):
        stem = track
    else:
        safe = re.sub(r"[^A-Za-z0-9_-]+", "_", track).strip("_")[-40:]
        stem = f"{safe}-{hashlib.sha256(track.encode()).hexdigest()[:12]}"
    return run_dir / TRACKS_DIR / f"{stem}.json"


def write_line(run_dir: Path, track: str, points: NDArray[np.float64]) -> Path:
    """Write a track's centre line (atomically: a reader sees the whole file or none).

    :param run_dir: the run directory.
    :param track: the track as the schedule names it.
    :param points: the centre polyline, shape (N, 2), metres.
    :returns: the file written.
    """
    import numpy as np

    xy = _checked(np.asarray(points, dtype=np.float64), track)
    # 0.1 mm is far below a pixel of any view; it keeps the file a few tens of KB.
    doc = {"track": track, "points": np.round(xy, 4).tolist()}
    path = line_path(run_dir, track)
    atomic_write_bytes(path, (json.dumps(doc, separators=(",", ":")) + "\n").encode())
    return path


def read_line(run_dir: Path, track: str) -> NDArray[np.float64] | None:
    """A track's centre line written by :func:`write_line`, or None when there is no file.

    :param run_dir: the run directory.
    :param track: the track as the schedule names it.
    :raises ValueError: the file is not a line of that track (what is wrong named).
    """
    import numpy as np

    path = line_path(run_dir, track)
    if not path.is_file():
        return None
    if path.stat().st_size > MAX_FILE_BYTES:
        raise ValueError(f"{path}: larger than {MAX_FILE_BYTES} bytes")
    try:
        doc: Any = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as exc:
        raise ValueError(f"{path}: not valid JSON: {exc}") from None
    if not isinstance(doc, dict) or doc.get("track") != track:
        raise ValueError(f"{path}: not the line of track {track!r}")
    points = doc.get("points")
    if not isinstance(points, list) or not all(
        isinstance(p, list)
        and len(p) == 2
        and all(isinstance(v, int | float) and not isinstance(v, bool) for v in p)
        for p in points
    ):
        raise ValueError(f"{path}: points: expected a list of [x, y] numbers")
    return _checked(np.asarray(points, dtype=np.float64).reshape(-1, 2), f"{path}")


def _checked(xy: NDArray[np.float64], where: str) -> NDArray[np.float64]:
    import numpy as np

    if xy.ndim != 2 or xy.shape[1] != 2 or not 2 <= len(xy) <= MAX_POINTS:
        raise ValueError(f"{where}: expected 2..{MAX_POINTS} points (N, 2), got {xy.shape}")
    if not np.isfinite(xy).all():
        raise ValueError(f"{where}: the points are not all finite")
    return xy
