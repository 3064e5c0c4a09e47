"""A snapshot as it travels: its kind, JSON-able metadata and weights, and the weights' format.

The weights are a safetensors blob of named float32/float64 tensors with the SHA-256 of the
tensors in its header (``__metadata__.sha256``): the format the checkpoints use
(``services.common.statefile``), read without pickle or ``torch.load``, because snapshots cross
the network and are read back from disk, and unpickling untrusted bytes runs code. The checksum is
there because a flipped bit in a tensor's bytes is otherwise a valid, different policy.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

SNAPSHOT_FORMAT = 2
"""Version of the snapshot layout (metadata fields and weights format); format 1 (a custom array
layout described in the metadata) is not read."""
FLOAT_DTYPES = (np.dtype(np.float32), np.dtype(np.float64))
"""The tensor types a snapshot holds."""
_MAX_HEADER = 100_000_000  # safetensors' own limit


class SnapshotError(ValueError):
    """A snapshot's metadata or weights are malformed; the message names the field."""


@dataclass(frozen=True)
class PolicyData:
    """A frozen policy as it travels: ``kind`` ("qtable" | "dqn"), JSON-able metadata, weights.

    :param kind: "qtable" or "dqn".
    :param metadata: JSON-able description (format, algorithm, state encoder).
    :param weights: the arrays as :func:`pack_weights` writes them.
    """

    kind: str
    metadata: dict[str, Any]
    weights: bytes


def pack_weights(arrays: Mapping[str, np.ndarray]) -> bytes:
    """Named float arrays as a snapshot's weights: a safetensors blob with their checksum.

    :param arrays: name -> float32 or float64 array (other types are refused).
    :raises SnapshotError: an array of another type.
    """
    from safetensors.numpy import save

    tensors: dict[str, np.ndarray] = {}
    for name, arr in arrays.items():
        a = np.asarray(arr)
        if a.dtype not in FLOAT_DTYPES:
            raise SnapshotError(f"weights.{name}: only float32/float64 are stored, got {a.dtype}")
        # (not np.ascontiguousarray: it turns a 0-d array into a 1-d one)
        tensors[name] = a.astype(a.dtype.newbyteorder("="), order="C", copy=False)
    return bytes(save(tensors, metadata={"sha256": _digest(tensors)}))


def read_weights(
    weights: bytes, expected: Mapping[str, tuple[np.dtype[Any], tuple[int, ...]]]
) -> dict[str, np.ndarray]:
    """The arrays of a snapshot's weights, checked against what the policy needs.

    :param weights: the blob :func:`pack_weights` wrote.
    :param expected: name -> (dtype, shape) of every tensor the policy needs, and no other.
    :returns: name -> a writable copy of the tensor, finite, of the expected dtype and shape.
    :raises SnapshotError: the blob is truncated or damaged (checksum), is not a safetensors blob,
        or holds other names, dtypes or shapes, or a value that is not finite.
    """
    if not isinstance(weights, bytes):
        raise SnapshotError(f"weights: expected bytes, got {type(weights).__name__}")
    meta = _header_metadata(weights)
    from safetensors.numpy import load

    try:
        arrays = load(weights)
    except KeyError as exc:  # a safetensors dtype numpy has no type for (e.g. F8_E4M3)
        raise SnapshotError(f"weights: a tensor of dtype {exc}, not F32/F64") from None
    except Exception as exc:  # the Rust side raises its own exception type
        raise SnapshotError(f"weights: truncated or malformed safetensors ({exc})") from None
    missing = sorted(set(expected) - set(arrays))
    extra = sorted(set(arrays) - set(expected))
    if missing or extra:
        raise SnapshotError(f"weights: tensors missing {missing}, unexpected {extra}")
    for name, (dtype, shape) in expected.items():
        arr = arrays[name]
        if arr.dtype != dtype or arr.shape != shape:
            raise SnapshotError(
                f"weights.{name}: expected {dtype} {shape}, got {arr.dtype} {arr.shape}"
            )
    if meta.get("sha256") != _digest(arrays):
        raise SnapshotError("weights: damaged (checksum mismatch)")
    for name, arr in arrays.items():
        if not np.isfinite(arr).all():
            raise SnapshotError(f"weights.{name}: holds a NaN or an infinity")
    return {name: arr.copy() for name, arr in arrays.items()}


def _header_metadata(weights: bytes) -> dict[str, Any]:
    """The ``__metadata__`` of a safetensors blob (safetensors' numpy API does not return it).

    :param weights: the blob.
    :raises SnapshotError: the header is truncated, unparseable or holds no checksum.
    """
    if len(weights) < 8:
        raise SnapshotError("weights: not a safetensors blob (truncated header)")
    n = int.from_bytes(weights[:8], "little")
    if n > min(_MAX_HEADER, len(weights) - 8):
        raise SnapshotError("weights: not a safetensors blob (truncated header)")
    try:
        header = json.loads(weights[8 : 8 + n])
    except (ValueError, RecursionError):
        raise SnapshotError("weights: not a safetensors blob (unparseable header)") from None
    meta = header.get("__metadata__") if isinstance(header, dict) else None
    if not isinstance(meta, dict) or not isinstance(meta.get("sha256"), str):
        raise SnapshotError("weights: no checksum in the safetensors header")
    return meta


def _digest(arrays: Mapping[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for name in sorted(arrays):
        arr = arrays[name]
        h.update(f"\0{name}\0{arr.dtype.name}\0{list(arr.shape)}\0".encode())
        little = np.ascontiguousarray(arr, dtype=arr.dtype.newbyteorder("<"))  # as stored
        h.update(little.reshape(-1).view(np.uint8).data)
    return h.hexdigest()
