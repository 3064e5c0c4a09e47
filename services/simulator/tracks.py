"""Tracks as data: JSON files of segments turned into a dense centre polyline.

A track file (``services/simulator/tracks/NAME.json``, or any file or extra directory a user names)
holds either a list of ``segments`` (straights and circular arcs, optionally repeated) or a list of
``points`` (a polyline in metres). Example::

    {"name": "zero", "closed": true, "width": 0.025,
     "start": {"x": 0.0, "y": 0.0, "heading_deg": 0.0},
     "segments": [{"type": "straight", "length": 3.0},
                  {"type": "arc", "radius": 1.0, "angle_deg": 180, "direction": "left"},
                  {"repeat": 2, "segments": [...]}]}

The start pose of the robot is derived, not stored: the paper defines d as the pixel column of the
line's LEFT edge and gives the maximum reward at d = W/2 = 50 (Eq. "reward"), so a robot that is "on
the line" in the reward's sense has its camera centre on the line's left edge. The start pose
therefore puts the camera centre (4 cm ahead of the axle) on the left edge of the line at
``start_s`` metres along the track, heading along the track: the first frame shows d = 50 and reward
0.5.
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
"""Line width in metres (2.5 cm: the 0.025 m road of the group's later code; docs/WORLD.md)."""

SAMPLE_SPACING = 0.005
"""Spacing of the dense centre polyline in metres: the chord error of a 1 m arc is 3 micrometres."""

CAMERA_AHEAD = 0.04
"""Camera centre ahead of the wheel axle in metres (docs/WORLD.md); gives the start pose."""

CLOSE_TOLERANCE = 0.002
"""A closed track's end must meet its start within this many metres."""

# Size limits: a track is sampled every SAMPLE_SPACING and its floor rendered at 1 mm per pixel,
# so a stray digit in a repeat count or a length would otherwise take gigabytes.
MAX_LENGTH = 1000.0
"""Longest centre line, metres (200,000 samples; the paper's tracks are 12 to 40 m)."""
MAX_WIDTH = 0.5
"""Widest line, metres."""
MAX_REPEAT = 10_000
"""Largest ``repeat`` count (the total length is bounded besides)."""
MAX_NESTING = 8
"""Deepest nesting of ``repeat`` blocks."""
MAX_POINTS = 100_000
"""Most ``points`` of a polyline track."""
MAX_COORD = 10_000.0
"""Largest absolute coordinate, metres (``start``, ``points``)."""
MAX_FLOOR_PIXELS = 250_000_000
"""Largest floor image: the line's bounding box grown by the half width and 0.1 m on each side,
at 1 mm per pixel and one byte each (250 MB, a 1000 m straight's; the slalom's is 29 MB)."""
MAX_FILE_BYTES = 16 * 1024 * 1024
"""Largest track file."""
TOUCH = 1e-6
"""Metres: two non-adjacent edges of the centre line nearer than this touch (refused)."""
_FLOOR_MARGIN = 0.1  # floor.MARGIN (floor.py imports this module, so it cannot be imported here)
_FLOOR_RESOLUTION = 0.001  # floor.RESOLUTION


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


def _number(
    value: Any, source: str, where: str, positive: bool = False, top: float | None = None
) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise _err(source, where, f"expected a finite number, got {value!r}")
    if positive and value <= 0:
        raise _err(source, where, f"must be > 0, got {value!r}")
    if top is not None and abs(value) > top:
        low = "0" if positive else f"{-top:g}"
        raise _err(source, where, f"must lie in {low}..{top:g}, got {value!r}")
    return float(value)


_SEGMENT_KEYS = {
    "straight": ("type", "length"),
    "arc": ("type", "radius", "angle_deg", "direction"),
    "repeat": ("repeat", "segments"),
}


def _measure(segments: Any, source: str, where: str, depth: int = 0) -> float:
    """Check a list of segments without sampling it and return its length in metres.

    Runs before any point is made, so that a huge repeat count or length is refused at once.
    """
    if not isinstance(segments, list) or not segments:
        raise _err(source, where, "expected a non-empty list of segments")
    total = 0.0
    for k, seg in enumerate(segments):
        here = f"{where}[{k}]"
        if not isinstance(seg, Mapping):
            raise _err(source, here, f"expected an object, got {seg!r}")
        kind = "repeat" if "repeat" in seg else seg.get("type")
        if kind not in _SEGMENT_KEYS:
            raise _err(source, f"{here}.type", f"expected 'straight' or 'arc', got {kind!r}")
        extra = sorted(str(key) for key in seg if key not in _SEGMENT_KEYS[kind])
        if extra:
            known = ", ".join(_SEGMENT_KEYS[kind])
            raise _err(source, f"{here}.{extra[0]}", f"unknown field of a {kind}; known: {known}")
        if kind == "repeat":
            count = seg["repeat"]
            if (
                isinstance(count, bool)
                or not isinstance(count, int)
                or not 1 <= count <= MAX_REPEAT
            ):
                raise _err(
                    source,
                    f"{here}.repeat",
                    f"expected an integer in 1..{MAX_REPEAT}, got {count!r}",
                )
            if depth >= MAX_NESTING:
                raise _err(source, here, f"repeat blocks nested deeper than {MAX_NESTING}")
            length = count * _measure(seg.get("segments"), source, f"{here}.segments", depth + 1)
        elif kind == "straight":
            length = _number(seg.get("length"), source, f"{here}.length", True, MAX_LENGTH)
        else:
            radius = _number(seg.get("radius"), source, f"{here}.radius", True, MAX_LENGTH)
            angle = _number(seg.get("angle_deg"), source, f"{here}.angle_deg", True, 360.0)
            length = radius * math.radians(angle)
        total += length
        if total > MAX_LENGTH:
            raise _err(
                source,
                here,
                f"makes the track longer than {MAX_LENGTH:g} m, the most a track may be",
            )
    return total


def _check_size(points: NDArray[np.float64], width: float, source: str, where: str) -> None:
    """Refuse a track whose floor image would be too large (see `MAX_FLOOR_PIXELS`)."""
    grow = 2 * (0.5 * width + _FLOOR_MARGIN)
    w, h = (points.max(axis=0) - points.min(axis=0) + grow).tolist()
    pixels = (w / _FLOOR_RESOLUTION + 1) * (h / _FLOOR_RESOLUTION + 1)
    if pixels > MAX_FLOOR_PIXELS:
        raise _err(
            source,
            where,
            f"its floor image would be {pixels / 1e6:.0f} MB ({w:.1f} m x {h:.1f} m at 1 mm per "
            f"pixel), at most {MAX_FLOOR_PIXELS / 1e6:.0f} MB: make the track more compact",
        )


def first_crossing(points: NDArray[np.float64], closed: bool) -> tuple[int, int] | None:
    """Two non-adjacent edges of a polyline that cross or touch, or None.

    Edges are bucketed in a grid of cells at least as large as the longest edge, so only edges
    in a common cell are compared: linear in the number of points for a track that keeps apart
    from itself. For a closed polyline the last and the first edge are adjacent.

    :param points: shape (N, 2); for a closed track the last point equals the first.
    """
    a, b = points[:-1], points[1:]
    n = len(a)
    if n < 3:
        return None
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    cell = max(float(np.max(hi - lo)), SAMPLE_SPACING) * 1.01
    base = np.floor(points.min(axis=0) / cell)
    c0 = (np.floor(lo / cell) - base).astype(np.int64)
    c1 = (np.floor(hi / cell) - base).astype(np.int64)
    width = int(c1[:, 0].max()) + 2
    edges, keys = [], []
    for dx in (0, 1):  # an edge no longer than a cell spans at most 2 x 2 cells
        for dy in (0, 1):
            ok = (c0[:, 0] + dx <= c1[:, 0]) & (c0[:, 1] + dy <= c1[:, 1])
            idx = np.nonzero(ok)[0]
            edges.append(idx)
            keys.append((c0[idx, 1] + dy) * width + c0[idx, 0] + dx)
    edge, key = np.concatenate(edges), np.concatenate(keys)
    order = np.lexsort((edge, key))
    edge, key = edge[order], key[order]
    for gap in range(1, len(key)):
        same = np.nonzero(key[gap:] == key[:-gap])[0]
        if not len(same):
            return None
        i, j = edge[same], edge[same + gap]
        apart = (j - i > 1) & ~(closed & (i == 0) & (j == n - 1))
        i, j = i[apart], j[apart]
        if len(i):
            hit = _edges_meet(a[i], b[i], a[j], b[j])
            if hit.any():
                k = int(np.argmax(hit))
                return int(i[k]), int(j[k])
    return None


def _edges_meet(
    p1: NDArray[np.float64],
    p2: NDArray[np.float64],
    q1: NDArray[np.float64],
    q2: NDArray[np.float64],
) -> NDArray[np.bool_]:
    """Whether each edge p1-p2 crosses q1-q2 or comes within `TOUCH` of it (a float sum of arcs
    that returns to an earlier point lands a few ulps beside it, not on it)."""

    def orient(o: NDArray[np.float64], u: NDArray[np.float64], v: NDArray[np.float64]) -> Any:
        cross = (u[:, 0] - o[:, 0]) * (v[:, 1] - o[:, 1]) - (u[:, 1] - o[:, 1]) * (
            v[:, 0] - o[:, 0]
        )
        return np.sign(cross)

    def gap(x: NDArray[np.float64], u: NDArray[np.float64], v: NDArray[np.float64]) -> Any:
        d = v - u
        t = np.clip(((x - u) * d).sum(axis=1) / np.maximum((d * d).sum(axis=1), 1e-300), 0, 1)
        return np.hypot(*(u + t[:, None] * d - x).T)

    crossing = (orient(p1, p2, q1) * orient(p1, p2, q2) < 0) & (
        orient(q1, q2, p1) * orient(q1, q2, p2) < 0
    )
    near = np.minimum.reduce([gap(p1, q1, q2), gap(p2, q1, q2), gap(q1, p1, p2), gap(q2, p1, p2)])
    return crossing | (near <= TOUCH)  # type: ignore[no-any-return]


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
    width = _number(data.get("width", DEFAULT_WIDTH), source, "width", True, MAX_WIDTH)
    description = data.get("description", "")
    if not isinstance(description, str):
        raise _err(source, "description", f"expected a string, got {description!r}")
    start = data.get("start", {})
    if not isinstance(start, Mapping):
        raise _err(source, "start", f"expected an object, got {start!r}")
    unknown_start = sorted(str(k) for k in start if k not in ("x", "y", "heading_deg"))
    if unknown_start:
        raise _err(source, f"start.{unknown_start[0]}", "unknown field; known: x, y, heading_deg")
    x0 = _number(start.get("x", 0.0), source, "start.x", top=MAX_COORD)
    y0 = _number(start.get("y", 0.0), source, "start.y", top=MAX_COORD)
    h0 = math.radians(_number(start.get("heading_deg", 0.0), source, "start.heading_deg"))

    if ("segments" in data) == ("points" in data):
        raise _err(source, "segments", "give exactly one of 'segments' or 'points'")
    form = "segments" if "segments" in data else "points"
    if form == "segments":
        _measure(data["segments"], source, "segments")
        pts, _, _, _ = _expand_segments(data["segments"], source, "segments", x0, y0, h0)
        points = np.array([(x0, y0), *pts], dtype=np.float64)
    else:
        raw = data["points"]
        if not isinstance(raw, list) or not 2 <= len(raw) <= MAX_POINTS:
            raise _err(source, "points", f"expected a list of 2..{MAX_POINTS} [x, y] pairs")
        if not all(
            isinstance(p, list)
            and len(p) == 2
            and all(isinstance(v, int | float) and not isinstance(v, bool) for v in p)
            for p in raw
        ):
            raise _err(source, "points", "expected a list of [x, y] pairs of numbers")
        points = np.asarray(raw, dtype=np.float64)
        if not np.all(np.isfinite(points)):
            raise _err(source, "points", "all coordinates must be finite")
        if np.any(np.abs(points) > MAX_COORD):
            raise _err(source, "points", f"coordinates must lie in -{MAX_COORD:g}..{MAX_COORD:g}")
        if closed and np.hypot(*(points[-1] - points[0])) > CLOSE_TOLERANCE:
            points = np.vstack([points, points[:1]])  # a point loop may omit the closing point
        if float(np.hypot(*np.diff(points, axis=0).T).sum()) > MAX_LENGTH:
            raise _err(
                source,
                "points",
                f"the track is longer than {MAX_LENGTH:g} m, the most a track may be",
            )
        points = _densify(points)
    _check_size(points, width, source, form)

    steps = np.hypot(*np.diff(points, axis=0).T)
    if np.any(steps <= 1e-9):
        raise _err(source, form, "repeated points")
    cumulative = np.concatenate([[0.0], np.cumsum(steps)])
    if closed:
        gap = float(np.hypot(*(points[-1] - points[0])))
        if gap > CLOSE_TOLERANCE:
            raise _err(source, "closed", f"the track ends {gap:.4f} m from its start")
        points[-1] = points[0]
    crossing = first_crossing(points, closed)
    if crossing is not None:
        x, y = points[crossing[0]]
        s0, s1 = (float(cumulative[i]) for i in crossing)
        raise _err(
            source,
            form,
            f"the centre line crosses itself near ({x:.3f}, {y:.3f}) m, {s0:.3f} m and {s1:.3f} m "
            "along it (a track must not cross or touch itself)",
        )

    length = float(cumulative[-1])
    start_s = _number(data.get("start_s", CAMERA_AHEAD), source, "start_s", top=MAX_LENGTH)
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
        description=description,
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
    size = path.stat().st_size
    if size > MAX_FILE_BYTES:
        raise TrackError(
            f"track {path}: the file is {size} bytes, at most {MAX_FILE_BYTES} (a track file)"
        )
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as exc:
        raise TrackError(f"track {path}: not valid JSON: {exc}") from None
    track = parse_track(data, source=str(path), default_name=path.stem)
    _CACHE[key] = track
    return track
