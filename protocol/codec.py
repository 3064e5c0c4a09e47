"""Bytes on the wire: encode and decode `protocol.messages` with full validation.

Layout (little endian; docs/PROTOCOL.md has a worked hex example)::

    offset 0   4 bytes   magic b"TSHF"
    offset 4   u32       H = header length in bytes
    offset 8   H bytes   UTF-8 JSON object: {"schema": str, "v": int, <fields>...,
                         "blobs": [{"name", "dtype", "shape", "offset", "nbytes"}, ...]}
                         (padded with spaces so the blobs start 8-byte aligned)
    8 + H      ...       the blobs' raw bytes, back to back in "blobs" order (arrays C-order)

Decoding rejects with `ProtocolError(reason)`: a payload larger than the expected type's
``MAX_BYTES`` before looking inside (``oversized``), then ``bad_magic``, ``truncated``,
``bad_header``, ``wrong_schema``, ``wrong_version``, ``bad_blobs``, ``trailing_bytes``,
``missing_field:<name>``, ``bad_field:<name>``, ``not_finite:<name>``. Unknown header fields and
unknown blobs are ignored, so a newer sender can add fields without breaking older receivers;
a field a type marks ``OPTIONAL`` (added to its version later) may be absent and then takes its
default, so an older sender still works with newer receivers.

`RejectCounter` counts rejections per (key, reason) and logs them rate-limited; `try_decode`
combines the two for receivers.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import threading
from collections.abc import Callable
from typing import Any, Final, TypeVar

import numpy as np

from protocol.errors import ProtocolError
from protocol.messages import BY_SCHEMA, MESSAGE_TYPES, Message

__all__ = [
    "MAGIC",
    "MAX_HEADER_BYTES",
    "ProtocolError",
    "RejectCounter",
    "decode",
    "decode_any",
    "encode",
    "try_decode",
]

MAGIC: Final[bytes] = b"TSHF"
"""First 4 bytes of every payload."""

MAX_HEADER_BYTES: Final[int] = 1024 * 1024
"""Largest JSON header accepted, whatever the type (bounds JSON parsing of snapshots)."""

_PREFIX_LEN: Final[int] = 8
_RESERVED: Final[frozenset[str]] = frozenset({"schema", "v", "blobs"})
_ITEMSIZE: Final[dict[str, int]] = {
    "uint8": 1,
    "int8": 1,
    "uint16": 2,
    "int16": 2,
    "uint32": 4,
    "int32": 4,
    "float32": 4,
    "uint64": 8,
    "int64": 8,
    "float64": 8,
}
"""Blob dtypes a header may declare (little endian); ours are all uint8, others are for unknown
(future) blobs, which are skipped but must still be laid out correctly."""

M = TypeVar("M", bound=Message)

# Per type: the names of header fields and of blob fields, in dataclass order (computed once).
_HEADER_FIELDS: Final[dict[type[Message], tuple[str, ...]]] = {}
_BLOB_FIELDS: Final[dict[type[Message], tuple[str, ...]]] = {}
for _cls in MESSAGE_TYPES:
    _names = tuple(f.name for f in dataclasses.fields(_cls))  # type: ignore[arg-type]
    assert not _RESERVED & set(_names), f"{_cls.__name__} uses a reserved header name"
    _HEADER_FIELDS[_cls] = tuple(n for n in _names if n not in _cls.BLOBS)
    _BLOB_FIELDS[_cls] = tuple(n for n in _names if n in _cls.BLOBS)
    _defaults = {
        f.name
        for f in dataclasses.fields(_cls)  # type: ignore[arg-type]
        if f.default is not dataclasses.MISSING
    }
    _bad_optional = _cls.OPTIONAL - (set(_HEADER_FIELDS[_cls]) & _defaults)
    assert not _bad_optional, f"{_cls.__name__}: optional {_bad_optional} lack a default"

_MAX_ANY: Final[int] = max(t.MAX_BYTES for t in MESSAGE_TYPES)


def encode(msg: Message) -> bytes:
    """Serialise a message (already validated at construction).

    :param msg: any message of `protocol.messages`.
    :returns: the payload, to ``put`` or ``reply`` as is.
    :raises ProtocolError: ``unknown_type`` for a non-message, ``oversized`` when the result
        exceeds the type's ``MAX_BYTES``.
    """
    cls = type(msg)
    fields = _HEADER_FIELDS.get(cls)
    if fields is None:
        raise ProtocolError("unknown_type", f"not a protocol message: {cls.__name__}")
    header: dict[str, Any] = {"schema": cls.SCHEMA, "v": cls.VERSION}
    for name in fields:
        header[name] = getattr(msg, name)
    blobs_meta: list[dict[str, Any]] = []
    parts: list[bytes] = []
    offset = 0
    for name in _BLOB_FIELDS[cls]:
        value = getattr(msg, name)
        data = value.tobytes() if isinstance(value, np.ndarray) else bytes(value)
        shape = list(value.shape) if isinstance(value, np.ndarray) else [len(data)]
        blobs_meta.append(
            {"name": name, "dtype": "uint8", "shape": shape, "offset": offset, "nbytes": len(data)}
        )
        parts.append(data)
        offset += len(data)
    header["blobs"] = blobs_meta
    try:
        text = json.dumps(header, separators=(",", ":"), ensure_ascii=False, allow_nan=False)
    except (TypeError, ValueError) as exc:  # unreachable for validated messages
        raise ProtocolError("bad_field", str(exc)) from None
    raw = text.encode("utf-8")
    raw += b" " * (-(len(raw) + _PREFIX_LEN) % 8)  # blobs start 8-byte aligned
    size = _PREFIX_LEN + len(raw) + offset
    if size > cls.MAX_BYTES or len(raw) > MAX_HEADER_BYTES:
        raise ProtocolError("oversized", f"{cls.__name__} of {size} bytes > {cls.MAX_BYTES}")
    return b"".join((MAGIC, len(raw).to_bytes(4, "little"), raw, *parts))


def _as_bytes(payload: object) -> bytes | bytearray | memoryview:
    if isinstance(payload, (bytes, bytearray, memoryview)):
        return payload
    try:
        raw: bytes = bytes(payload)  # type: ignore[call-overload]  # e.g. zenoh.ZBytes
    except Exception:
        raise ProtocolError("bad_payload", f"not bytes: {type(payload).__name__}") from None
    return raw


def _parse_blobs(
    meta: object, available: int
) -> tuple[dict[str, tuple[str, tuple[int, ...], int, int]], int]:
    """Check the blob table; return {name: (dtype, shape, start, nbytes)} and the blobs' total."""
    if type(meta) is not list:
        raise ProtocolError("bad_blobs", '"blobs" must be a list')
    out: dict[str, tuple[str, tuple[int, ...], int, int]] = {}
    offset = 0
    for entry in meta:
        if type(entry) is not dict:
            raise ProtocolError("bad_blobs", "entry is not an object")
        name, dtype, shape = entry.get("name"), entry.get("dtype"), entry.get("shape")
        start, nbytes = entry.get("offset"), entry.get("nbytes")
        if type(name) is not str or name in out:
            raise ProtocolError("bad_blobs", "missing, non-str or duplicate name")
        if type(dtype) is not str or dtype not in _ITEMSIZE:
            raise ProtocolError("bad_blobs", f"unsupported dtype of {name[:64]!r}")
        if type(shape) is not list or not all(type(d) is int and d >= 0 for d in shape):
            raise ProtocolError("bad_blobs", f"bad shape of {name[:64]!r}")
        if type(start) is not int or start != offset:
            raise ProtocolError("bad_blobs", "blobs must be back to back from offset 0")
        if type(nbytes) is not int or nbytes != math.prod(shape) * _ITEMSIZE[dtype]:
            raise ProtocolError("bad_blobs", f"nbytes of {name[:64]!r} does not match its shape")
        if offset + nbytes > available:
            raise ProtocolError("truncated", f"blob {name[:64]!r} runs past the payload")
        out[name] = (dtype, tuple(shape), start, nbytes)
        offset += nbytes
    return out, offset


def _decode(payload: object, expected: type[Message] | None) -> Message:
    data = _as_bytes(payload)
    n = len(data)
    if n > (expected.MAX_BYTES if expected is not None else _MAX_ANY):
        raise ProtocolError("oversized", f"{n} bytes")
    if n < _PREFIX_LEN:
        head = bytes(data[:4])
        raise ProtocolError("truncated" if MAGIC.startswith(head) else "bad_magic")
    if data[:4] != MAGIC:
        raise ProtocolError("bad_magic")
    hlen = int.from_bytes(data[4:8], "little")
    if hlen > MAX_HEADER_BYTES:
        raise ProtocolError("oversized", f"header of {hlen} bytes")
    if _PREFIX_LEN + hlen > n:
        raise ProtocolError("truncated", "header runs past the payload")
    try:
        header = json.loads(bytes(data[_PREFIX_LEN : _PREFIX_LEN + hlen]).decode("utf-8"))
    except (ValueError, RecursionError):  # bad UTF-8 or JSON, huge ints, deep nesting
        raise ProtocolError("bad_header", "not UTF-8 JSON") from None
    if type(header) is not dict:
        raise ProtocolError("bad_header", "not a JSON object")
    schema = header.get("schema")
    cls = BY_SCHEMA.get(schema) if type(schema) is str else None
    if cls is None or (expected is not None and cls is not expected):
        raise ProtocolError("wrong_schema", f"{str(schema)[:64]!r}")
    if n > cls.MAX_BYTES:
        raise ProtocolError("oversized", f"{n} bytes")
    version = header.get("v")
    if type(version) is not int or version != cls.VERSION:
        raise ProtocolError("wrong_version", f"{str(version)[:32]!r}")
    base = _PREFIX_LEN + hlen
    blobs, total = _parse_blobs(header.get("blobs"), n - base)
    if base + total != n:
        raise ProtocolError("trailing_bytes", f"{n - base - total} bytes after the blobs")
    kwargs: dict[str, Any] = {}
    for name in _HEADER_FIELDS[cls]:
        if name not in header:
            if name in cls.OPTIONAL:
                continue  # from a sender that predates the field: the default (null) stands
            raise ProtocolError(f"missing_field:{name}")
        kwargs[name] = header[name]
    for name in _BLOB_FIELDS[cls]:
        blob = blobs.get(name)
        if blob is None:
            raise ProtocolError(f"missing_field:{name}")
        dtype, shape, start, nbytes = blob
        want = cls.BLOBS[name]
        if dtype != "uint8" or (shape != want if want is not None else len(shape) != 1):
            raise ProtocolError(f"bad_field:{name}", f"dtype {dtype} shape {shape}")
        if want is None:
            kwargs[name] = bytes(data[base + start : base + start + nbytes])
        else:
            # Zero-copy view; read-only when the payload is `bytes`, else the message copies it.
            array = np.frombuffer(data, np.uint8, count=nbytes, offset=base + start)
            kwargs[name] = array.reshape(shape)
    try:
        return cls(**kwargs)
    except ProtocolError:
        raise
    except (TypeError, ValueError, OverflowError, RecursionError) as exc:  # belt and braces
        raise ProtocolError("bad_field", f"{type(exc).__name__}: {str(exc)[:120]}") from None


def decode(payload: bytes | bytearray | memoryview, expected: type[M]) -> M:
    """Parse and validate a payload that must hold a message of type ``expected``.

    :param payload: the received bytes (``sample.payload.to_bytes()``; a ``ZBytes`` also works).
    :param expected: the message class, e.g. `Frame`.
    :returns: the validated message.
    :raises ProtocolError: on any violation, with a reason code (see module doc).
    """
    if expected not in _HEADER_FIELDS:
        raise TypeError(f"not a protocol message type: {expected!r}")
    msg = _decode(payload, expected)
    assert isinstance(msg, expected)
    return msg


def decode_any(payload: bytes | bytearray | memoryview) -> Message:
    """Parse a payload of any known schema (tools, recorders); same checks as `decode`.

    :param payload: the received bytes.
    :raises ProtocolError: on any violation.
    """
    return _decode(payload, None)


class RejectCounter:
    """Thread-safe counts of rejected messages per (key, reason), logged rate-limited.

    A receiver under a flood of bad input must neither crash nor drown its log: each reason logs
    its first ``log_first`` rejections, then every ``log_every``-th. Keys come from the network,
    so at most ``max_keys`` distinct (key, reason) pairs are kept; later ones count under the
    key ``"<other>"``.

    :param name: who counts (the service), shown in log lines.
    :param logger: where to log; default ``logging.getLogger("trackshift.protocol")``.
    :param log_first: rejections logged per reason before rate-limiting.
    :param log_every: after that, log every n-th rejection of a reason.
    :param max_keys: cap on distinct (key, reason) pairs kept.
    """

    OTHER_KEY: Final[str] = "<other>"

    def __init__(
        self,
        name: str = "",
        logger: logging.Logger | None = None,
        log_first: int = 10,
        log_every: int = 1000,
        max_keys: int = 1024,
    ) -> None:
        self.name = name
        self._log = logger or logging.getLogger("trackshift.protocol")
        self._log_first = log_first
        self._log_every = max(1, log_every)
        self._max_keys = max_keys
        self._lock = threading.Lock()
        self._by_key: dict[tuple[str, str], int] = {}
        self._by_reason: dict[str, int] = {}
        self._total = 0

    def reject(self, key: object, reason: str, detail: str = "") -> None:
        """Count one rejected message and maybe log it.

        :param key: the key it arrived on (``str`` or ``zenoh.KeyExpr``).
        :param reason: the reason code (``ProtocolError.reason``).
        :param detail: optional human-readable detail for the log line.
        """
        key_text = str(key)[:200]
        with self._lock:
            pair = (key_text, reason)
            if pair not in self._by_key and len(self._by_key) >= self._max_keys:
                pair = (self.OTHER_KEY, reason)
            self._by_key[pair] = self._by_key.get(pair, 0) + 1
            count = self._by_reason.get(reason, 0) + 1
            self._by_reason[reason] = count
            self._total += 1
        if count <= self._log_first or count % self._log_every == 0:
            self._log.warning(
                "%srejected message on %s: %s%s (%d so far for this reason)",
                f"{self.name}: " if self.name else "",
                key_text,
                reason,
                f" ({detail[:200]})" if detail else "",
                count,
            )

    @property
    def total(self) -> int:
        """All rejections so far."""
        with self._lock:
            return self._total

    def as_dict(self) -> dict[str, int]:
        """Rejections per reason (what `LearnerStats.rejected` carries)."""
        with self._lock:
            return dict(self._by_reason)

    def by_key(self) -> dict[tuple[str, str], int]:
        """Rejections per (key, reason)."""
        with self._lock:
            return dict(self._by_key)


def try_decode(
    payload: bytes | bytearray | memoryview, expected: type[M], key: object, counter: RejectCounter
) -> M | None:
    """`decode`, but count and log a rejection and return None instead of raising.

    :param payload: the received bytes.
    :param expected: the message class.
    :param key: the key it arrived on, for the counter.
    :param counter: where rejections are counted.
    """
    try:
        return decode(payload, expected)
    except ProtocolError as exc:
        counter.reject(key, exc.reason, exc.detail)
        return None


P = TypeVar("P")


def try_parse(parse: Callable[[str], P], key: str, counter: RejectCounter) -> P | None:
    """A key's variable part by ``parse`` (a ``Keys.parse_*`` method), or None with the
    rejection counted: what every node does with the concrete key a sample came on.

    :param parse: raises `ProtocolError` for a key it does not accept.
    :param key: the sample's key.
    :param counter: where rejections are counted.
    """
    try:
        return parse(key)
    except ProtocolError as exc:
        counter.reject(key, exc.reason, exc.detail)
        return None
