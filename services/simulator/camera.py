"""The downward camera: 5 x 100 RGB pixels sampled from the floor at the robot's pose.

Geometry (docs/WORLD.md, "Coordinates and conventions"): the camera looks straight down, its centre
:data:`CAMERA_AHEAD` (4 cm) ahead of the wheel axle; the footprint is 100 x 5 pixels of
:data:`PIXEL_SIZE` (1.14 mm), 11.4 cm wide and 5.7 mm tall. Column 0 is the robot's far left, column
99 its far right (as the robot sees them); row 0 is the farthest ahead. Column j spans [j, j + 1) in
image coordinates, so the camera's optical axis lies at u = 50.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import NDArray

from protocol.messages import IMAGE_SHAPE
from services.simulator.floor import Floor
from services.simulator.scenes import GREY_WEIGHTS, Scene
from services.simulator.tracks import CAMERA_AHEAD

HEIGHT, WIDTH = IMAGE_SHAPE[0], IMAGE_SHAPE[1]
"""Image height and width in pixels (the width is W in the paper's reward, Eq. "reward")."""
PIXEL_SIZE = 0.00114
"""Metres per camera pixel on the floor (an 11.4 cm wide footprint)."""

_REACH = math.hypot(WIDTH / 2, HEIGHT / 2) * PIXEL_SIZE
"""Radius of the footprint around its centre, metres."""


def footprint_corners(x: float, y: float, theta: float) -> NDArray[np.float64]:
    """World corners of the camera footprint for a robot pose (front-left, front-right,
    back-right, back-left), shape (4, 2), metres."""
    c, s = math.cos(theta), math.sin(theta)
    cx, cy = x + CAMERA_AHEAD * c, y + CAMERA_AHEAD * s
    hw, hh = WIDTH / 2 * PIXEL_SIZE, HEIGHT / 2 * PIXEL_SIZE
    out = []
    for fwd, left in ((hh, hw), (hh, -hw), (-hh, -hw), (-hh, hw)):
        out.append((cx + fwd * c - left * s, cy + fwd * s + left * c))
    return np.array(out)


def sample_coverage(floor: Floor, x: float, y: float, theta: float) -> NDArray[np.uint8]:
    """Line coverage seen by the camera, shape (5, 100), uint8 0..255 (255 = all line).

    Bilinear sampling with ``cv2.warpAffine`` from a window of the mask around the camera: the
    window keeps the source small (remap's coordinates are 16-bit, and the straight's mask is
    40,000 px long) and the cost independent of the track's size.

    :param floor: the track's floor
    :param x: axle centre, metres
    :param y: axle centre, metres
    :param theta: heading, radians
    """
    c, s = math.cos(theta), math.sin(theta)
    res = floor.resolution
    # Camera centre in mask pixels.
    ccol, crow = floor.to_pixel(x + CAMERA_AHEAD * c, y + CAMERA_AHEAD * s)
    reach = _REACH / res + 2.0
    rows, cols = floor.mask.shape
    c0, c1 = max(int(ccol - reach), 0), min(int(ccol + reach) + 2, cols)
    r0, r1 = max(int(crow - reach), 0), min(int(crow + reach) + 2, rows)
    if c0 >= c1 or r0 >= r1:
        return np.zeros((HEIGHT, WIDTH), dtype=np.uint8)  # off the mask: bare floor
    k = PIXEL_SIZE / res
    # dst pixel (j, i) has its centre at lateral-left (50 - (j + 0.5)) px and forward
    # (2.5 - (i + 0.5)) px from the camera centre; left = (-s, c), forward = (c, s).
    lat0, fwd0 = (WIDTH / 2 - 0.5) * k, (HEIGHT / 2 - 0.5) * k
    m = np.array(
        [
            [k * s, -k * c, ccol - c0 - lat0 * s + fwd0 * c],
            [-k * c, -k * s, crow - r0 + lat0 * c + fwd0 * s],
        ]
    )
    out: NDArray[np.uint8] = cv2.warpAffine(  # type: ignore[assignment]  # cv2 stubs: uint8 in, uint8 out
        floor.mask[r0:r1, c0:c1],
        m,
        (WIDTH, HEIGHT),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=0,
    )
    return out


_LUTS: dict[Scene, NDArray[np.float32]] = {}


def _lut(scene: Scene) -> NDArray[np.float32]:
    """RGB of every coverage value 0..255: floor + coverage / 255 * (line - floor)."""
    lut = _LUTS.get(scene)
    if lut is None:
        floor = np.asarray(scene.floor_rgb, dtype=np.float32)
        step = np.asarray(scene.line_rgb, dtype=np.float32) - floor
        cov = np.arange(256, dtype=np.float32)[:, None] / np.float32(255)
        lut = _LUTS[scene] = floor + cov * step
    return lut


def colour(
    coverage: NDArray[np.uint8],
    scene: Scene,
    noise: NDArray[np.float32] | None = None,
) -> NDArray[np.uint8]:
    """Colour a coverage image with the scene (blended by coverage) and add camera noise.

    :param coverage: (5, 100) uint8 coverage
    :param scene: line and floor colours
    :param noise: (5, 100) grey-level noise added to all three channels, or None
    :return: (5, 100, 3) uint8 RGB, rounded to nearest and clipped to 0..255
    """
    img = _lut(scene).take(coverage, axis=0)
    if noise is not None:
        img += noise[..., None]
    np.maximum(img, 0.0, out=img)  # two ufuncs: np.clip's Python wrapper costs more here
    np.minimum(img, 255.0, out=img)
    np.rint(img, out=img)
    return img.astype(np.uint8)


_GREY = np.asarray(GREY_WEIGHTS, dtype=np.float32) / HEIGHT


def column_profile(image: NDArray[np.uint8]) -> NDArray[np.float32]:
    """Grey level of each column averaged over the rows, shape (100,).

    :param image: (5, 100, 3) uint8 RGB
    """
    prof: NDArray[np.float32] = image.sum(axis=0, dtype=np.float32) @ _GREY
    return prof


def detect_left_edge(image: NDArray[np.uint8], scene: Scene) -> float | None:
    """The paper's deviation d: the line's left edge, found on the image itself.

    The column means are compared with the scene's fixed threshold (with its polarity); d is the
    first floor-to-line transition from the left, placed sub-pixel by linear interpolation of the
    threshold crossing between the two pixel centres (pixel j's centre is at j + 0.5).

    :param image: (5, 100, 3) uint8 RGB
    :param scene: the scene (polarity and threshold)
    :return: d in [0, 100], or None when there is no left edge (no line, or the line already
        covers column 0)
    """
    prof = column_profile(image)
    # Positive where the column looks like line, whatever the polarity.
    q = (scene.threshold - prof) if scene.polarity == "dark_line" else (prof - scene.threshold)
    j = int(np.argmax(q > 0))  # first line column (0 also when there is none)
    if j == 0:
        return None  # no line at all, or the line covers column 0: no left edge
    a, b = float(q[j - 1]), float(q[j])
    return j - 0.5 + (-a) / (b - a)
