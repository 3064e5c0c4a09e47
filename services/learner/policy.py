"""Frozen policies: what a learner's snapshot holds and how to act with it.

This is the one learner module the evaluator may import (docs/ARCHITECTURE.md), so it stays small:
the observation type, the two state encoders, the snapshot format and :class:`GreedyPolicy`.
torch is imported only when a deep snapshot is rebuilt, so a Q-table evaluator does not pay for it.

Snapshot weights are raw little-endian float32/float64 arrays concatenated, described in the
metadata (name, dtype, shape, offset); no pickle and no ``torch.load``, because snapshots cross the
network and unpickling untrusted bytes runs code.

Greedy choice breaks ties at random with a seeded generator, in training and in evaluation: a
first-index tie-break picks action 0 (no movement) on a state whose Q-values are all still 0 and
freezes the robot (docs/METHODS.md, "Agents").
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

IMAGE_SHAPE = (5, 100, 3)
"""(rows, columns, RGB) of a camera frame."""
IMAGE_WIDTH = IMAGE_SHAPE[1]
N_ACTIONS = 9
SNAPSHOT_FORMAT = 1
"""Version of the snapshot metadata layout."""
_DTYPES = {"<f4": np.dtype("<f4"), "<f8": np.dtype("<f8")}


class SnapshotError(ValueError):
    """A snapshot's metadata or weights are malformed; the message names the field."""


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
        return (y >> 8).astype(np.uint8)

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


@dataclass(frozen=True)
class PolicyData:
    """A frozen policy as it travels: ``kind`` ("qtable" | "dqn"), JSON-able metadata, raw weights.

    :param kind: "qtable" or "dqn".
    :param metadata: JSON-able description (format, algorithm, state encoder, array layout).
    :param weights: the arrays' bytes, laid out as ``metadata["arrays"]`` says.
    """

    kind: str
    metadata: dict[str, Any]
    weights: bytes


def pack_arrays(arrays: Mapping[str, np.ndarray]) -> tuple[list[dict[str, Any]], bytes]:
    """Serialise named float arrays to one bytes object plus a JSON-able layout.

    :param arrays: name -> float32 or float64 array (other float types are refused).
    :returns: (layout, bytes); layout entries are {name, dtype, shape, offset}.
    """
    layout: list[dict[str, Any]] = []
    chunks: list[bytes] = []
    offset = 0
    for name, arr in arrays.items():
        a = np.asarray(arr)
        if a.dtype == np.float32:
            code = "<f4"
        elif a.dtype == np.float64:
            code = "<f8"
        else:
            raise SnapshotError(
                f"arrays.{name}: only float32/float64 are serialised, got {a.dtype}"
            )
        raw = np.ascontiguousarray(a, dtype=_DTYPES[code]).tobytes()
        layout.append({"name": name, "dtype": code, "shape": list(a.shape), "offset": offset})
        chunks.append(raw)
        offset += len(raw)
    return layout, b"".join(chunks)


def unpack_arrays(layout: Any, weights: bytes) -> dict[str, np.ndarray]:
    """Inverse of :func:`pack_arrays`, validating every entry against the bytes.

    :raises SnapshotError: naming the malformed entry.
    """
    if not isinstance(layout, list):
        raise SnapshotError("metadata.arrays: expected a list")
    out: dict[str, np.ndarray] = {}
    for i, entry in enumerate(layout):
        where = f"metadata.arrays[{i}]"
        if not isinstance(entry, Mapping):
            raise SnapshotError(f"{where}: expected a mapping")
        name, code, shape, offset = (entry.get(k) for k in ("name", "dtype", "shape", "offset"))
        if not isinstance(name, str):
            raise SnapshotError(f"{where}.name: expected a string")
        if code not in _DTYPES:
            raise SnapshotError(f"{where}.dtype: expected one of {sorted(_DTYPES)}, got {code!r}")
        if not isinstance(shape, list) or not all(isinstance(s, int) and s >= 0 for s in shape):
            raise SnapshotError(f"{where}.shape: expected a list of non-negative ints")
        if not isinstance(offset, int) or offset < 0:
            raise SnapshotError(f"{where}.offset: expected a non-negative int")
        dtype = _DTYPES[code]
        nbytes = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
        if offset + nbytes > len(weights):
            raise SnapshotError(
                f"{where}: {name} needs bytes up to {offset + nbytes}, got {len(weights)}"
            )
        arr = np.frombuffer(weights, dtype=dtype, count=nbytes // dtype.itemsize, offset=offset)
        out[name] = arr.reshape(shape).astype(dtype.newbyteorder("="))
    return out


def greedy_action(q: np.ndarray | list[float], rng: np.random.Generator) -> int:
    """Index of the largest Q-value, ties broken uniformly at random with ``rng``.

    :param q: the Q-values of one state.
    :param rng: the generator that breaks ties (one draw only when there is a tie).
    """
    values = q.tolist() if isinstance(q, np.ndarray) else q
    best = max(values)
    ties = [i for i, v in enumerate(values) if v == best]
    if len(ties) == 1:
        return ties[0]
    return ties[int(rng.random() * len(ties))]


class _Policy(Protocol):
    def reset(self, obs: Observation) -> None: ...
    def act(self, obs: Observation) -> int: ...


class GreedyPolicy:
    """A frozen policy acting with epsilon = 0 and no learning.

    Build it with :meth:`from_snapshot`; call :meth:`reset` on an episode's first frame and
    :meth:`act` on every frame (including the first one: ``act`` pushes the frame for stacked states
    unless it is the one just given to ``reset``).
    """

    def __init__(self, impl: _Policy) -> None:
        self._impl = impl

    @classmethod
    def from_snapshot(
        cls, kind: str, metadata: Mapping[str, Any], weights: bytes, seed: int
    ) -> GreedyPolicy:
        """Rebuild a frozen policy from a snapshot's parts.

        :param kind: "qtable" or "dqn".
        :param metadata: the snapshot's metadata.
        :param weights: the snapshot's weight bytes.
        :param seed: seed of the tie-breaking generator.
        :raises SnapshotError: on a malformed snapshot, naming the field.
        """
        if not isinstance(metadata, Mapping):
            raise SnapshotError("metadata: expected a mapping")
        fmt = metadata.get("format")
        if fmt != SNAPSHOT_FORMAT:
            raise SnapshotError(f"metadata.format: expected {SNAPSHOT_FORMAT}, got {fmt!r}")
        arrays = unpack_arrays(metadata.get("arrays"), weights)
        rng = np.random.default_rng(seed)
        if kind == "qtable":
            return cls(_QTablePolicy(metadata, arrays, rng))
        if kind == "dqn":
            return cls(_NetworkPolicy(metadata, arrays, rng))
        raise SnapshotError(f"kind: expected 'qtable' or 'dqn', got {kind!r}")

    def reset(self, obs: Observation) -> None:
        """Start an episode on its first frame."""
        self._impl.reset(obs)

    def act(self, obs: Observation) -> int:
        """The greedy action (0..8) for the current frame."""
        return self._impl.act(obs)


def _int_field(metadata: Mapping[str, Any], name: str) -> int:
    value = metadata.get(name)
    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        raise SnapshotError(f"metadata.{name}: expected a positive int, got {value!r}")
    return value


class _QTablePolicy:
    def __init__(
        self, metadata: Mapping[str, Any], arrays: dict[str, np.ndarray], rng: Any
    ) -> None:
        n_bins = _int_field(metadata, "n_bins")
        q = arrays.get("q")
        if q is None or q.shape != (n_bins, N_ACTIONS):
            raise SnapshotError(f"arrays.q: expected shape {(n_bins, N_ACTIONS)}")
        self._rows = q.tolist()
        self._bins = DeviationBins(n_bins)
        self._rng = rng

    def reset(self, obs: Observation) -> None:
        pass

    def act(self, obs: Observation) -> int:
        return greedy_action(self._rows[self._bins.encode(obs.deviation)], self._rng)


class _NetworkPolicy:
    def __init__(
        self, metadata: Mapping[str, Any], arrays: dict[str, np.ndarray], rng: Any
    ) -> None:
        import torch  # only deep snapshots pay for torch

        from services.learner.network import QNetwork

        frames = _int_field(metadata, "frame_stack")
        self._torch = torch
        self._net = QNetwork(frames=frames)
        expected = self._net.state_dict()
        if set(arrays) != set(expected):
            raise SnapshotError(f"arrays: expected names {sorted(expected)}, got {sorted(arrays)}")
        for name, tensor in expected.items():
            if tuple(arrays[name].shape) != tuple(tensor.shape):
                raise SnapshotError(f"arrays.{name}: expected shape {tuple(tensor.shape)}")
        self._net.load_state_dict(
            {k: torch.from_numpy(v.astype(np.float32)) for k, v in arrays.items()}
        )
        self._net.eval()
        self._stack = FrameStack(frames)
        self._rng = rng
        self._fresh = False

    def reset(self, obs: Observation) -> None:
        self._stack.reset(obs)
        self._fresh = True

    def act(self, obs: Observation) -> int:
        if not self._fresh:
            self._stack.push(obs)
        self._fresh = False
        with self._torch.inference_mode():
            x = self._torch.from_numpy(self._stack.tensor_array()).unsqueeze(0)
            q = self._net(x)[0].numpy()
        return greedy_action(q, self._rng)
