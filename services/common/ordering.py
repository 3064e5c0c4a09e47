"""Frames of one env, taken in ``seq`` order, one at a time, never from the future.

The simulator publishes an env's frames in order over one reliable publisher, so the only frame
a receiver takes is the one it expects next (``next_seq``). Every other frame is dropped:

- an older seq is a re-send or a replay of a frame already taken (``duplicates``); when its
  content differs from what was taken under that seq it is a forgery (``conflicts``);
- a later seq (``ahead``) means frames are missing: after a restart (ours: the frames after our
  checkpoint; the simulator's: it publishes its journal again), or a peer forged it. It is
  neither held nor acted on: it only marks a gap, which the simulator's replay (``EnvControl``
  op ``replay`` from ``next_seq``) fills. The replay publishes ``next_seq, next_seq + 1, ...`` in
  order over the same publisher as the live frames, so in-order delivery needs no buffer, and a
  forged frame of a later seq can never take the place of the real one.

When the simulator cannot replay, :meth:`resync` lets the next non-final frame ahead through
(the simulator's pending frame, re-sent until it is answered, is never final); the frames in
between are lost to this receiver, which logs it.
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass, field
from typing import Generic, Literal, TypeVar

T = TypeVar("T")

Verdict = Literal["taken", "duplicate", "conflict", "ahead", "resynced"]


def digest_of(payload: bytes) -> bytes:
    """A short fingerprint of a frame's bytes (a re-sent or replayed frame has the same)."""
    return hashlib.blake2b(payload, digest_size=16).digest()


@dataclass
class InOrder(Generic[T]):
    """The next-seq gate of one env's frames.

    :param next_seq: the first seq wanted.
    :param remember: fingerprints of the latest frames taken kept for the duplicate check.
    """

    next_seq: int = 0
    remember: int = 65_536
    digests: dict[int, bytes] = field(default_factory=dict)
    duplicates: int = 0
    """Frames of an old seq with the content taken (re-sends, replays)."""
    conflicts: int = 0
    """Frames of an old seq whose content differs from the frame taken: forged."""
    ahead: int = 0
    """Frames of a later seq than ``next_seq``, dropped."""
    resynced: int = 0
    """Frames ahead taken after :meth:`resync` (the frames before them are lost)."""
    gap_until: int = -1
    """The highest seq seen ahead; a gap while it is >= ``next_seq``."""
    resyncing: bool = False
    progressed_at: float = 0.0
    """``time.monotonic()`` when ``next_seq`` last moved."""
    asked_at: float = -1e9
    """When a replay was last asked for (see :meth:`should_ask`)."""

    def offer(self, seq: int, digest: bytes | None = None, *, final: bool = False) -> Verdict:
        """Judge a frame: ``taken`` (it is the next; ``next_seq`` moves on), ``resynced`` (taken
        after a :meth:`resync`), ``duplicate``, ``conflict`` (an old seq with other content) or
        ``ahead`` (dropped; marks a gap)."""
        if seq < self.next_seq:
            known = self.digests.get(seq)
            if digest is not None and known is not None and known != digest:
                self.conflicts += 1
                return "conflict"
            self.duplicates += 1
            return "duplicate"
        verdict: Verdict = "taken"
        if seq > self.next_seq:
            if not (self.resyncing and not final):
                self.ahead += 1
                self.gap_until = max(self.gap_until, seq)
                return "ahead"
            self.resyncing = False
            self.resynced += 1
            self.digests.clear()  # the seqs skipped were never taken
            verdict = "resynced"
        if digest is not None:
            self.digests[seq] = digest
            if len(self.digests) > self.remember:
                del self.digests[next(iter(self.digests))]
        self.next_seq = seq + 1
        self.progressed_at = time.monotonic()
        return verdict

    def push(
        self, seq: int, item: T, digest: bytes | None = None, *, final: bool = False
    ) -> list[T]:
        """Offer a frame; ``[item]`` when it is taken, else ``[]`` (see :meth:`offer`)."""
        return [item] if self.offer(seq, digest, final=final) in ("taken", "resynced") else []

    def filled(self) -> None:
        """The simulator accepted a replay from ``next_seq``: what it publishes comes in order,
        so the gap is no longer ours to track (a frame still ahead afterwards marks it again)."""
        self.gap_until = -1

    def resync(self) -> None:
        """The simulator cannot replay: take the next non-final frame ahead when it comes."""
        self.gap_until = -1
        self.resyncing = True

    def should_ask(self, quiet: float = 1.0, interval: float = 3.0) -> bool:
        """Whether to ask for a replay now: a gap, no progress for ``quiet`` seconds (a replay
        already on its way fills it frame by frame) and none asked for ``interval`` seconds."""
        now = time.monotonic()
        if not self.gap or now - self.progressed_at < quiet or now - self.asked_at < interval:
            return False
        self.asked_at = now
        return True

    @property
    def gap(self) -> bool:
        """A later frame was seen: frames before it are missing."""
        return self.gap_until >= self.next_seq and not self.resyncing

    def stats(self) -> dict[str, int]:
        """The counts, for a service's stats file."""
        return {
            "frames_ahead": self.ahead,
            "duplicate_frames": self.duplicates,
            "conflicting_duplicates": self.conflicts,
            "resynced": self.resynced,
        }
