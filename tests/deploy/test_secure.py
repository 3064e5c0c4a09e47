"""The secured deployment: the shipped router-secure.json5 and <service>-secure.json5 files, run
for real on loopback with throwaway TLS material and user file.

Shows that authenticated services exchange messages on their own keys, that the access control
drops writes outside a service's keys, and that a session without valid credentials or without
the CA can neither publish into the run nor read from it.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path

import pytest
import zenoh
from zenoh import CongestionControl

from tests.deploy.helpers import wait_until
from tests.deploy.secure import SecureRouter
from tests.deploy.tls import make_tls

RUN = "secure-test"
ROOT = f"trackshift/{RUN}"
SERVICES = ("simulator", "learner", "evaluator")


class Inbox:
    """Collects (key, payload) of every sample a subscriber gets, thread-safe."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.items: list[tuple[str, bytes]] = []

    def __call__(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.items.append((str(sample.key_expr), sample.payload.to_bytes()))

    def payloads(self) -> list[bytes]:
        with self._lock:
            return [payload for _, payload in self.items]

    def has(self, payload: bytes) -> bool:
        return payload in self.payloads()


def put(session: zenoh.Session, key: str, payload: bytes) -> None:
    session.put(key, payload, congestion_control=CongestionControl.BLOCK)


def deliver(session: zenoh.Session, key: str, inbox: Inbox | list[Inbox], payload: bytes) -> bool:
    """Put ``payload`` on ``key`` until every inbox has it (a subscriber's declaration takes a
    moment to reach the router); False if it never arrives.

    :param session: the sender.
    :param key: the key to put on.
    :param inbox: the receiving subscriber(s).
    :param payload: a payload unique to this call.
    """
    inboxes = inbox if isinstance(inbox, list) else [inbox]

    def sent_and_seen() -> bool:
        if all(box.has(payload) for box in inboxes):
            return True
        put(session, key, payload)
        return all(box.has(payload) for box in inboxes)

    return wait_until(sent_and_seen, timeout=10.0, step=0.1)


@pytest.mark.timeout(90)
def test_services_exchange_on_their_own_keys(secure_router: SecureRouter) -> None:
    sim_cfg = secure_router.client_config("simulator")
    learner_cfg = secure_router.client_config("learner")
    eval_cfg = secure_router.client_config("evaluator")
    with zenoh.open(sim_cfg) as sim, zenoh.open(learner_cfg) as learner, zenoh.open(eval_cfg) as ev:
        # simulator -> learner and evaluator: frames
        learner_frames, eval_frames = Inbox(), Inbox()
        learner.declare_subscriber(f"{ROOT}/sim/train/frame", learner_frames)
        ev.declare_subscriber(f"{ROOT}/sim/*/frame", eval_frames)
        assert deliver(sim, f"{ROOT}/sim/train/frame", [learner_frames, eval_frames], b"frame-1")

        # learner -> simulator: training commands; evaluator -> simulator: its env's commands
        sim_cmds = Inbox()
        sim.declare_subscriber(f"{ROOT}/sim/*/cmd", sim_cmds)
        assert deliver(learner, f"{ROOT}/sim/train/cmd", sim_cmds, b"cmd-train")
        assert deliver(ev, f"{ROOT}/sim/eval-0/cmd", sim_cmds, b"cmd-eval")

        # learner's announcements, evaluator's results reach the others
        announces, results = Inbox(), Inbox()
        ev.declare_subscriber(f"{ROOT}/learner/policy/announce", announces)
        learner.declare_subscriber(f"{ROOT}/evaluator/**", results)
        assert deliver(learner, f"{ROOT}/learner/policy/announce", announces, b"v1")
        assert deliver(ev, f"{ROOT}/evaluator/done", results, b"done")

        # evaluator queries the simulator's control and the learner's snapshots
        sim.declare_queryable(
            f"{ROOT}/sim/control", lambda q: q.reply(q.key_expr, b"env eval-0 open")
        )
        learner.declare_queryable(
            f"{ROOT}/learner/snapshot/*",
            lambda q: q.reply(q.key_expr, b"weights of " + str(q.key_expr).encode()),
        )

        def replies(key: str) -> list[bytes]:
            return [r.ok.payload.to_bytes() for r in ev.get(key, timeout=2.0) if r.ok is not None]

        assert wait_until(lambda: replies(f"{ROOT}/sim/control") == [b"env eval-0 open"])
        assert wait_until(
            lambda: (
                replies(f"{ROOT}/learner/snapshot/3")
                == [f"weights of {ROOT}/learner/snapshot/3".encode()]
            )
        )

        # liveliness: the simulator sees the learner's alive token
        token = learner.liveliness().declare_token(f"{ROOT}/alive/learner")
        try:
            assert wait_until(
                lambda: (
                    [
                        str(r.ok.key_expr)
                        for r in sim.liveliness().get(f"{ROOT}/alive/*", timeout=2.0)
                        if r.ok
                    ]
                    == [f"{ROOT}/alive/learner"]
                )
            )
        finally:
            token.undeclare()  # type: ignore[no-untyped-call]


@pytest.mark.timeout(90)
def test_acl_drops_writes_outside_a_services_keys(secure_router: SecureRouter) -> None:
    with (
        zenoh.open(secure_router.client_config("simulator")) as sim,
        zenoh.open(secure_router.client_config("learner")) as learner,
        zenoh.open(secure_router.client_config("evaluator")) as ev,
        zenoh.open(secure_router.client_config("evaluator")) as observer,
    ):
        # A session of its own watches the whole run (reading is open to every service): a
        # session's own subscribers get its puts locally, without the router, so the writers
        # cannot watch themselves.
        seen = Inbox()
        observer.declare_subscriber(f"{ROOT}/**", seen)
        # Establish each writer's route with an allowed put first.
        assert deliver(learner, f"{ROOT}/learner/stats", seen, b"learner-ok-1")
        assert deliver(sim, f"{ROOT}/sim/train/frame", seen, b"sim-ok-1")
        assert deliver(ev, f"{ROOT}/evaluator/result/0", seen, b"eval-ok-1")

        # Forbidden writes, each batch followed by an allowed put from the same session: one
        # session's samples reach the router over one link in order, so once the allowed one
        # arrived a forbidden one that got through would have arrived too.
        put(learner, f"{ROOT}/sim/train/frame", b"forged-frame")  # the simulator's key
        put(learner, f"{ROOT}/evaluator/done", b"forged-done")  # the evaluator's key
        put(learner, f"{ROOT}/sim/eval-0/cmd", b"forged-eval-cmd")  # the evaluator's env
        put(learner, f"{ROOT}/**", b"forged-wildcard")  # a put on a wildcard
        put(learner, "elsewhere/key", b"forged-outside")  # outside the project
        assert deliver(learner, f"{ROOT}/learner/stats", seen, b"learner-ok-2")

        put(ev, f"{ROOT}/sim/train/cmd", b"forged-train-cmd")  # only the learner drives "train"
        put(ev, f"{ROOT}/learner/policy/announce", b"forged-announce")
        put(ev, f"{ROOT}/sim/eval-0/frame", b"forged-eval-frame")
        assert deliver(ev, f"{ROOT}/evaluator/result/1", seen, b"eval-ok-2")

        put(sim, f"{ROOT}/sim/train/cmd", b"forged-cmd-by-sim")
        put(sim, f"{ROOT}/learner/snapshot/1", b"forged-snapshot")
        put(sim, f"{ROOT}/evaluator/done", b"forged-done-by-sim")
        assert deliver(sim, f"{ROOT}/sim/train/frame", seen, b"sim-ok-2")

        assert [p for p in seen.payloads() if p.startswith(b"forged")] == []
        # the allowed puts did all arrive, through the router
        assert {b"learner-ok-2", b"eval-ok-2", b"sim-ok-2"} <= set(seen.payloads())

        # A queryable on another service's key is never reached: the learner poses as the
        # simulator's control; the evaluator's query gets no reply.
        asked = threading.Event()

        def impostor(query: zenoh.Query) -> None:
            asked.set()
            query.reply(query.key_expr, b"forged-control")

        impostor_queryable = learner.declare_queryable(f"{ROOT}/sim/control", impostor)
        learner.declare_queryable(f"{ROOT}/learner/snapshot/*", lambda q: q.reply(q.key_expr, b"w"))
        # the learner's own snapshot queryable is reachable, so queries do get through...
        assert wait_until(
            lambda: (
                [
                    r.ok.payload.to_bytes()
                    for r in ev.get(f"{ROOT}/learner/snapshot/0", timeout=2.0)
                    if r.ok
                ]
                == [b"w"]
            )
        )
        # ... but the impostor control is not.
        assert [r.ok for r in ev.get(f"{ROOT}/sim/control", timeout=2.0) if r.ok] == []
        assert not asked.is_set()
        # (a session's own queryables answer its queries locally: drop the impostor first)
        impostor_queryable.undeclare()  # type: ignore[no-untyped-call]
        sim_asked = threading.Event()

        def control(query: zenoh.Query) -> None:
            sim_asked.set()
            query.reply(query.key_expr, b"x")

        sim.declare_queryable(f"{ROOT}/sim/control", control)
        assert wait_until(
            lambda: (
                [
                    r.ok.payload.to_bytes()
                    for r in ev.get(f"{ROOT}/sim/control", timeout=2.0)
                    if r.ok
                ]
                == [b"x"]
            )
        )
        # The learner may query the control too: a restarted learner asks it to replay the
        # training frames after its checkpoint, and gets the simulator's reply.
        sim_asked.clear()
        assert [
            r.ok.payload.to_bytes() for r in learner.get(f"{ROOT}/sim/control", timeout=2.0) if r.ok
        ] == [b"x"]
        assert sim_asked.is_set()
        # Nothing more: the simulator may not query at all (the learner's snapshots answer
        # the evaluator, above, but not the simulator).
        assert [r.ok for r in sim.get(f"{ROOT}/learner/snapshot/0", timeout=2.0) if r.ok] == []


def _intruder_peer(config: zenoh.Config) -> zenoh.Config:
    # As a peer, open() returns even when the router refuses the link: the intruder gets a
    # session and tries to use it. Bounded connect so that open() returns soon.
    config.insert_json5("mode", '"peer"')
    config.insert_json5("connect/timeout_ms", "{peer: 2000}")
    config.insert_json5("connect/exit_on_failure", "{peer: false}")
    config.insert_json5("listen/endpoints", "[]")
    return config


@pytest.mark.timeout(120)
def test_sessions_without_valid_credentials_cannot_publish_or_read(
    secure_router: SecureRouter, tmp_path: Path
) -> None:
    other_ca = make_tls(tmp_path / "other-ca", ca_name="someone else's CA").ca

    # As clients, every invalid variant is refused outright.
    refused = {
        "wrong password": secure_router.client_config("learner", password="not-the-password"),
        "another user's password": secure_router.client_config(
            "learner", password=secure_router.passwords["simulator"]
        ),
        "no credentials": secure_router.client_config("learner"),
        "untrusted router certificate": secure_router.client_config("learner", ca=other_ca),
    }
    refused["no credentials"].insert_json5("transport/auth/usrpwd", "{}")
    plain_tcp = zenoh.Config.from_json5(
        json.dumps(
            {
                "mode": "client",
                "connect": {"endpoints": [f"tcp/127.0.0.1:{secure_router.port}"]},
                "scouting": {"multicast": {"enabled": False}},
            }
        )
    )
    refused["plain tcp to the TLS port"] = plain_tcp
    for what, config in refused.items():
        config.insert_json5("connect/timeout_ms", "{client: 2000}")
        with pytest.raises(zenoh.ZError):
            zenoh.open(config).close()  # type: ignore[no-untyped-call]
            pytest.fail(f"{what}: the router accepted the session")

    # As peers they get a session, but it reaches nobody, in either direction, while the
    # authenticated services keep exchanging messages next to them.
    with (
        zenoh.open(secure_router.client_config("simulator")) as sim,
        zenoh.open(secure_router.client_config("learner")) as learner,
        zenoh.open(
            _intruder_peer(secure_router.client_config("learner", password="wrong"))
        ) as bad_pw,
        zenoh.open(_intruder_peer(secure_router.client_config("evaluator", ca=other_ca))) as bad_ca,
    ):
        for intruder in (bad_pw, bad_ca):
            assert intruder.info.routers_zid() == [] and intruder.info.peers_zid() == []
        sim_cmds, learner_frames = Inbox(), Inbox()
        sim.declare_subscriber(f"{ROOT}/sim/*/cmd", sim_cmds)
        learner.declare_subscriber(f"{ROOT}/sim/train/frame", learner_frames)
        stolen = {id(s): Inbox() for s in (bad_pw, bad_ca)}
        for intruder in (bad_pw, bad_ca):
            intruder.declare_subscriber(f"{ROOT}/**", stolen[id(intruder)])

        for i in range(5):
            put(bad_pw, f"{ROOT}/sim/train/cmd", b"forged-cmd-%d" % i)
            put(bad_ca, f"{ROOT}/sim/train/cmd", b"forged-cmd-ca-%d" % i)
            assert deliver(learner, f"{ROOT}/sim/train/cmd", sim_cmds, b"cmd-%d" % i)
            assert deliver(sim, f"{ROOT}/sim/train/frame", learner_frames, b"frame-%d" % i)

        assert [p for p in sim_cmds.payloads() if p.startswith(b"forged")] == []
        # (an intruder's subscriber does see its own puts, locally: nothing else)
        for inbox in stolen.values():
            assert [p for p in inbox.payloads() if not p.startswith(b"forged")] == []
