"""The :class:`~services.common.peers.Peers` ports over Zenoh queries."""

from __future__ import annotations

import zenoh

from protocol.codec import RejectCounter, encode, try_decode
from protocol.keys import Keys
from protocol.messages import EnvControl, EnvControlReply, PolicySnapshot

CONTROL_TIMEOUT_S = 10.0
SNAPSHOT_TIMEOUT_S = 10.0


class ZenohPeers:
    """Asks the run's simulator and learner over ``session``; answers are decoded and checked,
    a malformed one is counted in ``rejects`` and taken as no answer.

    :param session: an open Zenoh session (closed by the caller).
    :param keys: the run's keys.
    :param rejects: where malformed answers are counted.
    :param control_timeout: seconds to wait for the simulator.
    """

    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        rejects: RejectCounter,
        control_timeout: float = CONTROL_TIMEOUT_S,
    ) -> None:
        self.session = session
        self.keys = keys
        self.rejects = rejects
        self.control_timeout = control_timeout

    def control(self, request: EnvControl) -> EnvControlReply | None:
        key = self.keys.control()
        for reply in self.session.get(key, payload=encode(request), timeout=self.control_timeout):
            if reply.ok is None:
                continue
            answer = try_decode(reply.ok.payload.to_bytes(), EnvControlReply, key, self.rejects)
            if answer is not None:
                return answer
        return None

    def snapshot(self, version: int) -> PolicySnapshot | None:
        key = self.keys.snapshot(version)
        for reply in self.session.get(key, timeout=SNAPSHOT_TIMEOUT_S):
            if reply.ok is None:
                continue
            snap = try_decode(reply.ok.payload.to_bytes(), PolicySnapshot, key, self.rejects)
            if snap is not None:
                return snap
        return None
