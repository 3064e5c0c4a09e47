"""What a policy sees: one camera frame, and the two ways the learners turn frames into a state."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocol.messages import IMAGE_SHAPE, IMAGE_WIDTH


@dataclass(frozen=True, slots=True)
class Observation:
    """One camera frame as a learner sees it.

    :param image: uint8 RGB image of shape (5, 100, 3).
    :param deviation: the line's left-edge column in [0, 100], or None when no edge was found
        (a terminal frame).
    """

    image: np.ndarray
    deviation: float | None

    def __post_init__(self) -> None:
        img = self.image
        if not isinstance(img, np.ndarray) or img.dtype != np.uint8 or img.shape != IMAGE_SHAPE:
            shape = getattr(img, "shape", None)
            dtype = getattr(img, "dtype", type(img).__name__)
            raise ValueError(f"image: expected uint8 {IMAGE_SHAPE}, got {dtype} {shape}")
        d = self.deviation
        if d is not None and not (isinstance(d, int | float) and math.isfinite(d)):
            raise ValueError(f"deviation: expected a finite number or None, got {d!r}")


class DeviationBins:
    """The Q-tables' state: the normalised deviation (d - W/2)/(W/2) in [-1, 1] in ``n`` equal bins.

    A missing deviation (no edge found) maps to the last bin: it only happens on terminal frames,
    whose next-state value the update never reads.

    :param n: number of bins (the paper's 33).
    """

    def __init__(self, n: int = 33) -> None:
        if n < 1:
            raise ValueError(f"n_bins: must be >= 1, got {n}")
        self.n = n
        self._half = IMAGE_WIDTH / 2

    def encode(self, deviation: float | None) -> int:
        """The bin index of ``deviation`` (0 .. n - 1)."""
        if deviation is None:
            return self.n - 1
        x = (deviation - self._half) / self._half
        b = int((x + 1.0) * 0.5 * self.n)
        return 0 if b < 0 else (self.n - 1 if b >= self.n else b)


MAX_FRAME_STACK = 16
"""Most frames in a stack: the learner's config refuses more, and a snapshot asking for more is
refused before a network that large is built."""


class FrameStack:
    """The deep learners' state: the last ``k`` frames in grayscale, stacked, oldest first.

    Frames are kept as uint8 (what replay memories store); :meth:`tensor_array` gives the network
    input, float32 in [0, 1] of shape (k, 5, 100). On reset the stack is filled with copies of the
    first frame. Grayscale is the integer BT.601 luma (77 R + 150 G + 29 B + 128) >> 8, exact and
    cheap, so a replayed state equals the state the agent saw.

    :param k: frames in the stack (the paper's 3).
    """

    def __init__(self, k: int = 3) -> None:
        if k < 1:
            raise ValueError(f"frame_stack: must be >= 1, got {k}")
        self.k = k
        self.frames = np.zeros((k, IMAGE_SHAPE[0], IMAGE_SHAPE[1]), dtype=np.uint8)

    @staticmethod
    def gray(image: np.ndarray) -> np.ndarray:
        """uint8 (5, 100) luma of a uint8 (5, 100, 3) RGB image."""
        rgb = image.astype(np.uint16)
        y = rgb[..., 0] * 77 + rgb[..., 1] * 150 + rgb[..., 2] * 29 + 128
        luma: np.ndarray = (y >> 8).astype(np.uint8)
        return luma

    def reset(self, obs: Observation) -> None:
        """Start an episode: every slot holds the first frame."""
        self.frames[:] = self.gray(obs.image)

    def push(self, obs: Observation) -> None:
        """Append a frame, dropping the oldest."""
        self.frames[:-1] = self.frames[1:]
        self.frames[-1] = self.gray(obs.image)

    def tensor_array(self) -> np.ndarray:
        """The network input: float32 (k, 5, 100) in [0, 1]."""
        return self.frames.astype(np.float32) / np.float32(255.0)
