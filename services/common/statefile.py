"""The one on-disk format of the state a service resumes from: data only, never code.

A state file is a safetensors file: an 8-byte little-endian header length, a JSON header, then
the raw bytes of the tensors. Arrays (numpy, or torch tensors stored through numpy) are the
tensors; everything else is a tagged JSON tree in the header's ``__metadata__`` entry ``tree``,
beside ``format`` (:data:`MAGIC`), ``version``, ``kind`` (which service wrote it) and ``sha256``
(of the tree and every tensor). In the tree, JSON null/bools/ints/strs/lists stand for
themselves and every object is a one-key tag:

- ``{"d": {...}}`` a dict with str keys, ``{"m": [[k, v], ...]}`` one with other keys;
- ``{"t": [...]}`` a tuple, ``{"b": "<base64>"}`` bytes, ``{"f": "<hex>"}`` a NaN or an
  infinity (its IEEE bits, so the payload is kept; finite floats are JSON numbers, which Python
  writes and reads back exactly);
- ``{"a": name}`` a numpy array, ``{"n": name}`` a numpy scalar (a 0-d tensor), ``{"T": name}``
  a torch tensor (torch is imported only when one is read back).

Loading checks all of it and raises :class:`StateFileError` naming the file and what to do;
nothing in a file is ever evaluated or unpickled. Files of the older pickle formats are
recognised by their first bytes and refused with their own message.
"""

from __future__ import annotations

import base64
import hashlib
import json
import math
import struct
import sys
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

MAGIC = "trackshift.state"
"""``__metadata__.format`` of every state file."""
VERSION = 1
"""Layout version this build writes and reads."""
FRESH = "remove the run directory or rerun with --fresh"
"""What an operator does about a state file that is refused."""
LEGACY = "written by an older trackshift (pickle), which is not read; rerun with --fresh"

LEARNER_FILE = "checkpoints/learner.safetensors"
"""The learner's checkpoint in the run directory."""
EVALUATOR_FILE = "state/evaluator.safetensors"
"""The evaluator's state in the run directory."""
LEGACY_FILES = {"learner": "checkpoints/learner.pt", "evaluator": "state/evaluator.pkl"}
"""Where older builds kept the same state, pickled: refused, never read."""

_MAX_HEADER = 100_000_000  # safetensors' own limit
_DTYPES = frozenset(["bool", "uint8", "uint16", "uint32", "uint64", "int8", "int16", "int32",
                     "int64", "float16", "float32", "float64"])  # fmt: skip


class StateFileError(ValueError):
    """A state file that cannot be resumed from: unreadable, of another format, or not this
    run's. The message names the file and says what to do."""


def refuse(label: str, problem: str) -> StateFileError:
    """The error for ``label`` (a path as the operator knows it) with ``problem``."""
    return StateFileError(f"{label}: {problem}; {FRESH}")


def label_of(path: Path) -> str:
    """A state file's name within the run directory (``state/evaluator.safetensors``)."""
    return f"{path.parent.name}/{path.name}"


def refuse_legacy(path: Path) -> NoReturn:
    """Raise for a file of an older, pickled format found where state is read."""
    raise StateFileError(f"{label_of(path)}: {LEGACY}")


# -- writing ---------------------------------------------------------------------------------
def dumps(kind: str, tree: Any) -> bytes:
    """``tree`` as the bytes of a state file of ``kind`` (the service's name).

    :raises TypeError: a value the format cannot hold (naming where it is in the tree).
    """
    from safetensors.numpy import save

    arrays: dict[str, np.ndarray] = {}
    text = json.dumps(_enc(tree, arrays, "state"), allow_nan=False, separators=(",", ":"))
    meta = {"format": MAGIC, "version": str(VERSION), "kind": kind, "tree": text,
            "sha256": _digest(text, arrays)}  # fmt: skip
    return bytes(save(arrays, metadata=meta))


def save(path: Path, kind: str, tree: Any) -> None:
    """Write ``tree`` to ``path`` atomically (a reader sees the old file or the new one)."""
    from services.common.files import atomic_write_bytes

    atomic_write_bytes(path, dumps(kind, tree))


def _enc(x: Any, arrays: dict[str, np.ndarray], where: str) -> Any:
    if x is None or isinstance(x, bool | str):
        return x
    if isinstance(x, np.generic):  # before int/float: np.float64 is a float
        return {"n": _put(arrays, np.asarray(x), where)}
    if isinstance(x, int):
        return int(x)
    if isinstance(x, float):
        if math.isfinite(x):
            return float(x)
        return {"f": struct.pack("<d", x).hex()}
    if isinstance(x, bytes | bytearray):
        return {"b": base64.b64encode(bytes(x)).decode("ascii")}
    if isinstance(x, np.ndarray):
        return {"a": _put(arrays, x, where)}
    if isinstance(x, list):
        return [_enc(v, arrays, f"{where}[{i}]") for i, v in enumerate(x)]
    if isinstance(x, tuple):
        return {"t": [_enc(v, arrays, f"{where}[{i}]") for i, v in enumerate(x)]}
    if isinstance(x, dict):
        if all(isinstance(k, str) for k in x):
            return {"d": {k: _enc(v, arrays, f"{where}.{k}") for k, v in x.items()}}
        return {"m": [[_enc(k, arrays, f"{where} key"), _enc(v, arrays, f"{where}[{k!r}]")]
                      for k, v in x.items()]}  # fmt: skip
    torch = sys.modules.get("torch")  # a tensor exists only once torch is imported
    if torch is not None and isinstance(x, torch.Tensor):
        try:
            arr = x.detach().cpu().contiguous().numpy()
        except TypeError as exc:
            raise TypeError(f"{where}: cannot store a {x.dtype} tensor ({exc})") from None
        return {"T": _put(arrays, arr, where)}
    raise TypeError(f"{where}: cannot store a {type(x).__name__}")


def _put(arrays: dict[str, np.ndarray], arr: np.ndarray, where: str) -> str:
    if arr.dtype.name not in _DTYPES:
        raise TypeError(f"{where}: cannot store an array of dtype {arr.dtype}")
    name = str(len(arrays))
    # (not np.ascontiguousarray: it turns a 0-d array into a 1-d one)
    arrays[name] = arr.astype(arr.dtype.newbyteorder("="), order="C", copy=False)
    return name


def _digest(text: str, arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256(text.encode("utf-8"))
    for name in sorted(arrays):
        arr = arrays[name]
        h.update(f"\0{name}\0{arr.dtype.name}\0{list(arr.shape)}\0".encode())
        h.update(arr.reshape(-1).view(np.uint8).data)  # C-contiguous: no copy
    return h.hexdigest()


# -- reading ---------------------------------------------------------------------------------
def load(path: Path, kind: str, label: str | None = None) -> Any:
    """The tree of the state file at ``path``, written by service ``kind``.

    :param label: the file's name in messages (default: ``<folder>/<file>``).
    :raises StateFileError: the file cannot be read, is not a state file of this version and
        kind, or is damaged.
    """
    label = label or label_of(path)
    return loads(read_bytes(path, label), kind, label)


def read_bytes(path: Path, label: str | None = None) -> bytes:
    """The bytes of a state file.

    :raises StateFileError: it cannot be read.
    """
    try:
        return path.read_bytes()
    except OSError as exc:
        raise refuse(label or label_of(path), f"cannot be read ({exc.strerror or exc})") from None


def loads(data: bytes, kind: str, label: str) -> Any:
    """:func:`load` of bytes already read."""
    if _is_pickle(data):
        raise StateFileError(f"{label}: {LEGACY}")
    if len(data) < 8:
        raise refuse(label, "not a trackshift checkpoint (truncated header)")
    n = int.from_bytes(data[:8], "little")
    if n > _MAX_HEADER:
        raise refuse(label, "not a trackshift checkpoint (bad header length)")
    if n > len(data) - 8:
        raise refuse(label, "not a trackshift checkpoint (truncated header)")
    try:
        header = json.loads(data[8 : 8 + n])
    except (ValueError, RecursionError):
        raise refuse(label, "not a trackshift checkpoint (unparseable header)") from None
    meta = header.get("__metadata__") if isinstance(header, dict) else None
    if not isinstance(meta, dict) or meta.get("format") != MAGIC:
        raise refuse(label, "not a trackshift checkpoint (no trackshift marker)")
    if meta.get("version") != str(VERSION):
        raise refuse(label, f"state format {meta.get('version')!r}, this trackshift reads "
                            f"{VERSION}")  # fmt: skip
    if meta.get("kind") != kind:
        raise refuse(label, f"holds state of the {meta.get('kind')!r}, not of the {kind!r}")
    text = meta.get("tree")
    if not isinstance(text, str):
        raise refuse(label, "not a trackshift checkpoint (no state tree)")
    from safetensors.numpy import load as load_tensors

    try:
        arrays = load_tensors(data)
    except Exception as exc:  # the Rust side raises its own exception type
        raise refuse(label, f"truncated or corrupted ({exc})") from None
    if meta.get("sha256") != _digest(text, arrays):
        raise refuse(label, "corrupted (checksum mismatch)")
    try:
        return _dec(json.loads(text), arrays)
    except (ValueError, TypeError, KeyError, RecursionError) as exc:
        raise refuse(label, f"corrupted state tree ({exc})") from None


def _is_pickle(data: bytes) -> bool:
    """The first bytes of a pickle (protocol 2+), of ``torch.save``'s zip of pickles, or of the
    simulator's old checkpoints (a 2-byte format number, then a pickle)."""
    return (
        (data[:1] == b"\x80" and data[1:2] in (b"\x02", b"\x03", b"\x04", b"\x05"))
        or data[:4] == b"PK\x03\x04"
        or (data[:3] == b"\x01\x00\x80")
    )


def _dec(x: Any, arrays: dict[str, np.ndarray]) -> Any:
    if x is None or isinstance(x, bool | int | float | str):
        return x
    if isinstance(x, list):
        return [_dec(v, arrays) for v in x]
    if not isinstance(x, dict) or len(x) != 1:
        raise ValueError("a node is neither a value nor a one-key tag")
    ((tag, v),) = x.items()
    if tag == "d" and isinstance(v, dict):
        return {k: _dec(item, arrays) for k, item in v.items()}
    if tag == "m" and isinstance(v, list):
        out = {}
        for pair in v:
            if not isinstance(pair, list) or len(pair) != 2:
                raise ValueError("a mapping entry is not a [key, value] pair")
            out[_dec(pair[0], arrays)] = _dec(pair[1], arrays)
        return out
    if tag == "t" and isinstance(v, list):
        return tuple(_dec(item, arrays) for item in v)
    if tag == "b" and isinstance(v, str):
        return base64.b64decode(v, validate=True)
    if tag == "f" and isinstance(v, str) and len(v) == 16:
        return struct.unpack("<d", bytes.fromhex(v))[0]
    if tag in ("a", "n", "T") and isinstance(v, str):
        arr = arrays[v]
        if tag == "a":
            return arr
        if tag == "n":
            if arr.shape != ():
                raise ValueError(f"scalar {v} has shape {arr.shape}")
            return arr[()]
        import torch

        return torch.from_numpy(arr)
    raise ValueError(f"unknown tag {tag!r}")


RESTORE_ERRORS: tuple[type[Exception], ...] = (
    ValueError, TypeError, KeyError, IndexError, AttributeError, RuntimeError, ArithmeticError
)  # fmt: skip
"""What putting a well-formed tree of the wrong shape into objects raises (``load_state_dict``,
``from_data``): the file does not fit this service, and is refused as such."""


# -- checking what a tree holds --------------------------------------------------------------
def expect(value: Any, kind: type | tuple[type, ...], where: str) -> Any:
    """``value`` when it is of ``kind`` (a bool is not an int here unless ``kind`` says so).

    :raises ValueError: naming ``where`` and what was found.
    """
    kinds = kind if isinstance(kind, tuple) else (kind,)
    if (isinstance(value, bool) and bool not in kinds) or not isinstance(value, kinds):
        names = " or ".join("None" if k is type(None) else k.__name__ for k in kinds)
        raise ValueError(f"{where}: expected {names}, got {type(value).__name__}")
    return value


def expect_record(value: Any, kinds: tuple[type, ...], where: str) -> list[Any]:
    """``value`` when it is a list of ``len(kinds)`` fields, each of its kind (:func:`expect`).

    :raises ValueError: naming ``where`` and the count or the field that is wrong.
    """
    expect(value, list, where)
    if len(value) != len(kinds):
        raise ValueError(f"{where}: expected {len(kinds)} fields, got {len(value)}")
    return [expect(v, k, where) for v, k in zip(value, kinds, strict=True)]


def expect_dict(value: Any, keys: tuple[str, ...], where: str) -> dict[str, Any]:
    """``value`` when it is a dict holding at least ``keys``.

    :raises ValueError: naming ``where`` and the first missing key.
    """
    expect(value, dict, where)
    missing = [k for k in keys if k not in value]
    if missing:
        raise ValueError(f"{where}: no {missing[0]!r}")
    return value  # type: ignore[no-any-return]


def expect_floats(value: Any, n: int, where: str) -> tuple[float, ...]:
    """``value`` as ``n`` finite floats (``value`` itself one float, or a tuple or list).

    :raises ValueError: naming ``where`` and what was found.
    """
    items = value if isinstance(value, tuple | list) else (value,)
    if len(items) != n or not all(isinstance(v, float) and math.isfinite(v) for v in items):
        raise ValueError(f"{where}: expected {n} finite floats, got {value!r}")
    return tuple(items)
