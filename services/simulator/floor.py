"""The floor: a line-coverage mask rendered once per track.

The mask is single-channel uint8 at :data:`RESOLUTION` (1 mm per pixel): 255 where a floor pixel is
fully covered by the line, 0 where it is bare, partial values on the edges. Coverage comes from the
DISTANCE of the pixel centre to the centre curve (a box filter across the edge), not from a thick
polyline: ``cv2.polylines(thickness=25, LINE_AA)`` was measured to draw about 27.4 px and shift d by
about 1 px (docs/WORLD.md, "The floor and the camera"). Only the track's bounding box plus a margin
is stored (the 40 m straight is 9 MB, the slalom 29 MB); floors are cached per process since tracks
are shared by environment instances.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from services.simulator.tracks import Track

RESOLUTION = 0.001
"""Metres per floor pixel."""

MARGIN = 0.1
"""Bare floor kept around the line's bounding box, metres (beyond it the camera sees bare floor
anyway: the camera samples outside the mask as floor)."""

_CHUNK = 16
"""Polyline edges rendered together (one numpy window per chunk)."""


@dataclass(frozen=True, eq=False)
class Floor:
    """A track's line-coverage mask and the mapping from world metres to mask pixels."""

    mask: NDArray[np.uint8]
    """Coverage, shape (rows, cols); row r, column c has its centre at world
    (origin_x + c * resolution, origin_y + r * resolution)."""
    origin_x: float
    """World x of the centre of mask pixel (0, 0), metres."""
    origin_y: float
    """World y of the centre of mask pixel (0, 0), metres."""
    resolution: float
    """Metres per pixel."""

    def to_pixel(self, x: float, y: float) -> tuple[float, float]:
        """World metres -> (column, row) in mask pixel coordinates (integers at pixel centres)."""
        return (x - self.origin_x) / self.resolution, (y - self.origin_y) / self.resolution


def _segment_distance(
    px: NDArray[np.float64], py: NDArray[np.float64], a: NDArray[np.float64], b: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Distance from each pixel (px, py: shape (H, W)) to the nearest segment a[k] -> b[k]."""
    d = b - a  # (K, 2)
    len2 = np.maximum((d**2).sum(axis=1), 1e-18)
    rx = px[..., None] - a[:, 0]  # (H, W, K)
    ry = py[..., None] - a[:, 1]
    t = np.clip((rx * d[:, 0] + ry * d[:, 1]) / len2, 0.0, 1.0)
    ex = rx - t * d[:, 0]
    ey = ry - t * d[:, 1]
    result: NDArray[np.float64] = np.sqrt((ex * ex + ey * ey).min(axis=-1))
    return result


def render_floor(track: Track, resolution: float = RESOLUTION, margin: float = MARGIN) -> Floor:
    """Render a track's coverage mask (uncached; see :func:`floor_for`).

    :param track: the track
    :param resolution: metres per pixel
    :param margin: bare floor around the line's bounding box, metres
    """
    pts = track.points
    half = 0.5 * track.width
    lo = pts.min(axis=0) - half - margin
    hi = pts.max(axis=0) + half + margin
    cols, rows = (np.ceil((hi - lo) / resolution).astype(int) + 1).tolist()
    mask = np.zeros((rows, cols), dtype=np.uint8)
    reach = half + 2 * resolution  # pixels farther than this from a chunk's edges stay bare
    for k in range(0, len(pts) - 1, _CHUNK):
        a = pts[k : k + _CHUNK]
        b = pts[k + 1 : k + _CHUNK + 1]
        a = a[: len(b)]
        blo = np.minimum(a.min(axis=0), b.min(axis=0)) - reach
        bhi = np.maximum(a.max(axis=0), b.max(axis=0)) + reach
        c0, r0 = np.maximum(np.floor((blo - lo) / resolution).astype(int), 0).tolist()
        c1, r1 = np.minimum(np.ceil((bhi - lo) / resolution).astype(int) + 1, [cols, rows]).tolist()
        xs = lo[0] + resolution * np.arange(c0, c1)
        ys = lo[1] + resolution * np.arange(r0, r1)
        px, py = np.meshgrid(xs, ys)
        dist = _segment_distance(px, py, a, b)
        # Box-filter coverage of a pixel by the band |distance| <= half-width.
        cover = np.clip((half - dist) / resolution + 0.5, 0.0, 1.0)
        window = mask[r0:r1, c0:c1]
        np.maximum(window, np.rint(cover * 255.0).astype(np.uint8), out=window)
    return Floor(mask=mask, origin_x=float(lo[0]), origin_y=float(lo[1]), resolution=resolution)


_FLOORS: dict[int, tuple[Track, Floor]] = {}


def floor_for(track: Track) -> Floor:
    """The track's floor, rendered on first use and cached for the life of the process.

    :param track: the track (cached by identity; ``load_track`` returns one object per file)
    """
    hit = _FLOORS.get(id(track))
    if hit is not None and hit[0] is track:
        return hit[1]
    floor = render_floor(track)
    _FLOORS[id(track)] = (track, floor)  # keeps the track alive, so its id is not reused
    return floor
