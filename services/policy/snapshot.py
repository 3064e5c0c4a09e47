"""A snapshot as it travels: its kind, JSON-able metadata and raw weights, and their layout.

Snapshot weights are raw little-endian float32/float64 arrays concatenated, described in the
metadata (name, dtype, shape, offset); no pickle and no ``torch.load``, because snapshots cross the
network and unpickling untrusted bytes runs code.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

SNAPSHOT_FORMAT = 1
"""Version of the snapshot metadata layout."""
_DTYPES: dict[str, np.dtype[Any]] = {"<f4": np.dtype("<f4"), "<f8": np.dtype("<f8")}


class SnapshotError(ValueError):
    """A snapshot's metadata or weights are malformed; the message names the field."""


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
