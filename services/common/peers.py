"""What a service's core asks of the others, without saying how: the transport's ports.

A core publishes through an :data:`Emit` (a Zenoh put, or the in-process runner's queue) and
asks questions through :class:`Peers` (a Zenoh query, or a direct call to the other core). Both
are synchronous and never block without bound; an answer that does not come is None.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

from protocol.messages import EnvControl, EnvControlReply, Message, PolicySnapshot

Emit = Callable[[Message], None]
"""Publish one message (its key is :func:`protocol.routes.key_of`)."""


class Peers(Protocol):
    """The questions one service asks another."""

    def control(self, request: EnvControl) -> EnvControlReply | None:
        """The simulator's answer to an env request (open, close, replay); None: no answer."""
        ...

    def snapshot(self, version: int) -> PolicySnapshot | None:
        """The learner's snapshot of policy ``version``; None: it has none or did not answer."""
        ...


class NoPeers:
    """Peers that never answer: a core on its own (tests, tools that drive one core)."""

    def control(self, request: EnvControl) -> EnvControlReply | None:
        return None

    def snapshot(self, version: int) -> PolicySnapshot | None:
        return None
