"""Tracks as data: JSON files of segments turned into a dense centre polyline.

A track file (``services/simulator/tracks/NAME.json``, or any file or extra directory a user names)
holds either a list of ``segments`` (straights and circular arcs, optionally repeated) or a list of
``points`` (a polyline in metres). Example::

    {"name": "zero", "closed": true, "width": 0.025,
     "start": {"x": 0.0, "y": 0.0, "heading_deg": 0.0},
     "segments": [{"type": "straight", "length": 3.0},
                  {"type": "arc", "radius": 1.0, "angle_deg": 180, "direction": "left"},
                  {"repeat": 2, "segments": [...]}]}

The start pose of the robot is derived, not stored: SPEC defines d as the pixel column of the
line's LEFT edge and gives the maximum reward at d = W/2 = 50, so a robot that is "on the line"
in the reward's sense has its camera centre on the line's left edge. The start pose therefore puts
the camera centre (4 cm ahead of the axle) on the left edge of the line at ``start_s`` metres along
the track, heading along the track: the first frame shows d = 50 and reward 0.5.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

BUILTIN_DIR = Path(__file__).resolve().parent / "tracks"
"""Directory of the built-in track files."""

TRACK_PATH_ENV = "TRACKSHIFT_TRACK_PATH"
"""Environment variable: extra track directories, separated by ``os.pathsep``."""

DEFAULT_WIDTH = 0.025
"""Line width in metres (SPEC: 2.5 cm, the successor code's 0.025 m road)."""

SAMPLE_SPACING = 0.005
"""Spacing of the dense centre polyline in metres: the chord error of a 1 m arc is 3 micrometres."""

CAMERA_AHEAD = 0.04
"""Camera centre ahead of the wheel axle in metres (SPEC). Used here to derive the start pose."""

CLOSE_TOLERANCE = 0.002
"""A closed track's end must meet its start within this many metres."""


class TrackError(ValueError):
    """A track file or track data is malformed; the message names the source and the field."""


@dataclass(frozen=True)
class Pose:
    """A planar pose of the robot's wheel axle centre."""

    x: float
    """metres"""
    y: float
    """metres"""
    theta: float
    """heading in radians, counter-clockwise from +x"""


@dataclass(frozen=True, eq=False)
class Track:
    """A line on the floor: its dense centre polyline and the robot's start pose."""

    name: str
    """Track name (the file's stem unless the file says otherwise)."""
    points: NDArray[np.float64] = field(repr=False)
    """Dense centre polyline, shape (N, 2), metres. For a closed track the last point equals the
    first."""
    cumulative: NDArray[np.float64] = field(repr=False)
    """Arc length at each point, shape (N,), metres; ``cumulative[-1]`` is the track length."""
    closed: bool
    """True if the line is a loop (driven in the direction of its points)."""
    width: float
    """Line width in metres."""
    start: Pose
    """Robot start pose: camera centre on the line's left edge, heading along the track."""
    start_s: float
    """Arc length, metres, of the point under the camera at the start pose."""
    source: str
    """Where the track came from (a file path or ``<data>``)."""
    description: str = ""
    """Free text from the track file."""

    def fingerprint(self) -> dict[str, Any]:
        """What identifies the line a simulation ran on (name and a digest of the geometry),
        so a checkpoint stored by track name finds out when the file has changed since."""
        h = hashlib.sha256(np.ascontiguousarray(self.points, dtype="<f8").tobytes())
        h.update(repr((self.closed, self.width, self.start, self.start_s)).encode())
        return {"name": self.name, "points": len(self.points), "sha256": h.hexdigest()}

    @property
    def length(self) -> float:
        """Length of the centre line in metres (one lap for a closed track)."""
        return float(self.cumulative[-1])

    def point_at(self, s: float) -> tuple[float, float, float]:
        """Centre point and tangent heading at arc length ``s``.

        :param s: metres along the track (wrapped for closed tracks, clipped for open ones)
        :return: (x, y, heading) in metres and radians
        """
        length = self.length
        s = s % length if self.closed else min(max(s, 0.0), length)
        i = int(np.searchsorted(self.cumulative, s, side="right")) - 1
        i = min(max(i, 0), len(self.points) - 2)
        p0, p1 = self.points[i], self.points[i + 1]
        seg = float(self.cumulative[i + 1] - self.cumulative[i])
        t = 0.0 if seg <= 0 else (s - float(self.cumulative[i])) / seg
        x, y = p0 + t * (p1 - p0)
        heading = math.atan2(float(p1[1] - p0[1]), float(p1[0] - p0[0]))
        return float(x), float(y), heading


def _err(source: str, where: str, problem: str) -> TrackError:
    return TrackError(f"track {source}: field {where!r}: {problem}")


def _number(value: Any, source: str, where: str, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise _err(source, where, f"expected a finite number, got {value!r}")
    if positive and value <= 0:
        raise _err(source, where, f"must be > 0, got {value!r}")
    return float(value)


def _expand_segments(
    segments: Any, source: str, where: str, x: float, y: float, heading: float
) -> tuple[list[tuple[float, float]], float, float, float]:
    """Sample a list of segments; return the points (without the start point) and the end state."""
    if not isinstance(segments, list) or not segments:
        raise _err(source, where, "expected a non-empty list of segments")
    out: list[tuple[float, float]] = []
    for k, seg in enumerate(segments):
        here = f"{where}[{k}]"
        if not isinstance(seg, Mapping):
            raise _err(source, here, f"expected an object, got {seg!r}")
        if "repeat" in seg:
            count = seg["repeat"]
            if isinstance(count, bool) or not isinstance(count, int) or count < 1:
                raise _err(source, f"{here}.repeat", f"expected an integer >= 1, got {count!r}")
            for _ in range(count):
                pts, x, y, heading = _expand_segments(
                    seg.get("segments"), source, f"{here}.segments", x, y, heading
                )
                out += pts
            continue
        kind = seg.get("type")
        if kind == "straight":
            length = _number(seg.get("length"), source, f"{here}.length", positive=True)
            n = max(1, math.ceil(length / SAMPLE_SPACING))
            for i in range(1, n + 1):
                d = length * i / n
                out.append((x + d * math.cos(heading), y + d * math.sin(heading)))
            x, y = out[-1]
        elif kind == "arc":
            radius = _number(seg.get("radius"), source, f"{here}.radius", positive=True)
            angle = math.radians(_number(seg.get("angle_deg"), source, f"{here}.angle_deg", True))
            direction = seg.get("direction")
            if direction not in ("left", "right"):
                raise _err(
                    source, f"{here}.direction", f"expected 'left' or 'right', got {direction!r}"
                )
            sign = 1.0 if direction == "left" else -1.0
            # The arc's centre lies on the turning side, one radius away.
            cx = x - sign * radius * math.sin(heading)
            cy = y + sign * radius * math.cos(heading)
            n = max(1, math.ceil(radius * angle / SAMPLE_SPACING))
            for i in range(1, n + 1):
                h = heading + sign * angle * i / n
                out.append((cx + sign * radius * math.sin(h), cy - sign * radius * math.cos(h)))
            heading += sign * angle
            x, y = out[-1]
        else:
            raise _err(source, f"{here}.type", f"expected 'straight' or 'arc', got {kind!r}")
    return out, x, y, heading


def _densify(points: NDArray[np.float64]) -> NDArray[np.float64]:
    """Split polyline edges longer than SAMPLE_SPACING so progress search stays local."""
    out = [points[:1]]
    for p0, p1 in itertools.pairwise(points):
        n = max(1, math.ceil(float(np.hypot(*(p1 - p0))) / SAMPLE_SPACING))
        t = np.arange(1, n + 1, dtype=np.float64)[:, None] / n
        out.append(p0 + t * (p1 - p0))
    return np.concatenate(out)


def parse_track(data: Any, source: str = "<data>", default_name: str = "track") -> Track:
    """Build a :class:`Track` from plain data (a parsed track file).

    :param data: mapping with ``segments`` or ``points`` and optional ``name``, ``closed``,
        ``width``, ``start`` (``x``, ``y``, ``heading_deg``), ``start_s``, ``description``
    :param source: where the data came from, for error messages
    :param default_name: name used when the data has none
    :raises TrackError: naming the source and the offending field
    """
    if not isinstance(data, Mapping):
        raise _err(source, "<top>", "expected a JSON object")
    known = {"name", "description", "closed", "width", "start", "start_s", "segments", "points"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise _err(source, unknown[0], f"unknown field; known fields: {sorted(known)}")
    name = data.get("name", default_name)
    if not isinstance(name, str) or not name:
        raise _err(source, "name", f"expected a non-empty string, got {name!r}")
    closed = data.get("closed", False)
    if not isinstance(closed, bool):
        raise _err(source, "closed", f"expected true or false, got {closed!r}")
    width = _number(data.get("width", DEFAULT_WIDTH), source, "width", positive=True)
    start = data.get("start", {})
    if not isinstance(start, Mapping):
        raise _err(source, "start", f"expected an object, got {start!r}")
    x0 = _number(start.get("x", 0.0), source, "start.x")
    y0 = _number(start.get("y", 0.0), source, "start.y")
    h0 = math.radians(_number(start.get("heading_deg", 0.0), source, "start.heading_deg"))

    if ("segments" in data) == ("points" in data):
        raise _err(source, "segments", "give exactly one of 'segments' or 'points'")
    if "segments" in data:
        pts, _, _, _ = _expand_segments(data["segments"], source, "segments", x0, y0, h0)
        points = np.array([(x0, y0), *pts], dtype=np.float64)
    else:
        raw = data["points"]
        try:
            points = np.asarray(raw, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise _err(source, "points", f"expected a list of [x, y] pairs ({exc})") from None
        if points.ndim != 2 or points.shape[1] != 2 or len(points) < 2:
            raise _err(source, "points", "expected at least two [x, y] pairs")
        if not np.all(np.isfinite(points)):
            raise _err(source, "points", "all coordinates must be finite")
        if closed and np.hypot(*(points[-1] - points[0])) > CLOSE_TOLERANCE:
            points = np.vstack([points, points[:1]])  # a point loop may omit the closing point
        points = _densify(points)

    steps = np.hypot(*np.diff(points, axis=0).T)
    if np.any(steps <= 1e-9):
        raise _err(source, "points" if "points" in data else "segments", "repeated points")
    cumulative = np.concatenate([[0.0], np.cumsum(steps)])
    if closed:
        gap = float(np.hypot(*(points[-1] - points[0])))
        if gap > CLOSE_TOLERANCE:
            raise _err(source, "closed", f"the track ends {gap:.4f} m from its start")
        points[-1] = points[0]

    length = float(cumulative[-1])
    start_s = _number(data.get("start_s", CAMERA_AHEAD), source, "start_s")
    if not closed and not 0.0 <= start_s < length:
        raise _err(source, "start_s", f"must lie in [0, {length:.3f}) m")
    track = Track(
        name=name,
        points=points,
        cumulative=cumulative,
        closed=closed,
        width=width,
        start=Pose(0.0, 0.0, 0.0),
        start_s=start_s,
        source=source,
        description=str(data.get("description", "")),
    )
    # Camera centre on the line's left edge at start_s; the axle sits CAMERA_AHEAD behind it.
    cx, cy, heading = track.point_at(start_s)
    ex = cx - 0.5 * width * math.sin(heading)
    ey = cy + 0.5 * width * math.cos(heading)
    pose = Pose(
        ex - CAMERA_AHEAD * math.cos(heading), ey - CAMERA_AHEAD * math.sin(heading), heading
    )
    object.__setattr__(track, "start", pose)
    return track


def track_dirs(extra_dirs: Iterable[str | os.PathLike[str]] = ()) -> list[Path]:
    """Directories searched for named tracks: built-ins, ``$TRACKSHIFT_TRACK_PATH``, then extras.

    :param extra_dirs: more directories (a later directory's file shadows an earlier one's)
    """
    dirs = [BUILTIN_DIR]
    env = os.environ.get(TRACK_PATH_ENV, "")
    dirs += [Path(p) for p in env.split(os.pathsep) if p]
    dirs += [Path(p) for p in extra_dirs]
    return dirs


def _named_files(extra_dirs: Iterable[str | os.PathLike[str]] = ()) -> dict[str, Path]:
    files: dict[str, Path] = {}
    for d in track_dirs(extra_dirs):
        if d.is_dir():
            for f in sorted(d.glob("*.json")):
                files[f.stem] = f
    return files


def known_tracks(extra_dirs: Iterable[str | os.PathLike[str]] = ()) -> list[str]:
    """Names of the tracks found in the track directories, sorted.

    :param extra_dirs: more directories to search besides the built-ins and the environment's
    """
    return sorted(_named_files(extra_dirs))


_CACHE: dict[tuple[str, float], Track] = {}


def load_track(
    name_or_path: str | os.PathLike[str], extra_dirs: Sequence[str | os.PathLike[str]] = ()
) -> Track:
    """Load a track by name (from the track directories) or from a JSON file path.

    Tracks are cached per process by resolved file and modification time, so environments share
    one :class:`Track` (and its rendered floor).

    :param name_or_path: a known track name, or a path to a ``.json`` track file
    :param extra_dirs: more directories to search for named tracks
    :raises ValueError: unknown name (the message lists the known names)
    :raises TrackError: malformed file (the message names the file and the field)
    """
    text = os.fspath(name_or_path)
    path = Path(text)
    if text.endswith(".json") or os.sep in text or (os.altsep and os.altsep in text):
        if not path.is_file():
            raise ValueError(f"track file {text!r} does not exist")
    else:
        files = _named_files(extra_dirs)
        if text not in files:
            raise ValueError(f"unknown track {text!r}; known tracks: {', '.join(sorted(files))}")
        path = files[text]
    path = path.resolve()
    key = (str(path), path.stat().st_mtime)
    cached = _CACHE.get(key)
    if cached is not None:
        return cached
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise TrackError(f"track {path}: not valid JSON: {exc}") from None
    track = parse_track(data, source=str(path), default_name=path.stem)
    _CACHE[key] = track
    return track
