"""A service's stop signals: the handler only records them, so any number of SIGINT/SIGTERM,
delivered at once or nested inside one another, stop the service cleanly and never hang it."""

from __future__ import annotations

import os
import signal
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from services.common.runtime import (
    StopFlag,
    ignore_stop_signals,
    interrupt_once,
    stop_event_on_signals,
)
from tests.common.helpers import kill, start_learner, wait_for_line

SIGNALS = (signal.SIGINT, signal.SIGTERM)


@pytest.fixture
def stop() -> Iterator[StopFlag]:
    """The service handlers installed in this (pytest's main) thread, restored afterwards."""
    previous = {sig: signal.getsignal(sig) for sig in SIGNALS}
    try:
        yield stop_event_on_signals()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


@pytest.mark.timeout(30)
def test_the_handler_survives_many_and_nested_signals(stop: StopFlag) -> None:
    handler = signal.getsignal(signal.SIGTERM)
    assert callable(handler) and signal.getsignal(signal.SIGINT) is handler
    assert not stop.is_set()
    for _ in range(1000):
        handler(signal.SIGTERM, None)
    assert stop.is_set() and stop.signum == signal.SIGTERM

    # Nested for real: SIGINT's handler raises SIGTERM while it runs, so the service's
    # handler runs inside it, again and again, down to a depth of 50.
    depth = 0

    def outer(signum: int, frame: object) -> None:
        nonlocal depth
        depth += 1
        if depth < 50:
            signal.raise_signal(signal.SIGINT)  # delivered here, inside this handler
        signal.raise_signal(signal.SIGTERM)
        handler(signum, frame)

    signal.signal(signal.SIGINT, outer)
    for _ in range(20):
        os.kill(os.getpid(), signal.SIGINT)
        os.kill(os.getpid(), signal.SIGTERM)
    signal.raise_signal(signal.SIGINT)
    assert depth >= 50 and stop.is_set()


@pytest.mark.timeout(30)
def test_wait_returns_when_set_from_a_signal_or_on_timeout(stop: StopFlag) -> None:
    assert stop.wait(0.0) is False and stop.wait(0.2) is False
    waiter_saw: list[bool] = []
    waiter = threading.Thread(target=lambda: waiter_saw.append(stop.wait(20.0)))
    waiter.start()
    signal.raise_signal(signal.SIGTERM)  # the handler runs here, in the main thread
    waiter.join(20.0)
    assert waiter_saw == [True]
    assert stop.wait() is True and stop.wait(0.0) is True


def test_a_stop_flag_set_by_hand() -> None:
    flag = StopFlag()
    assert not flag.is_set() and flag.signum == 0
    flag.set()
    assert flag.is_set() and flag.wait(0.0)


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_a_service_given_a_burst_of_signals_exits_cleanly(tmp_path: Path) -> None:
    proc, log = start_learner(tmp_path, tmp_path / "run", "learner")
    try:
        wait_for_line(proc, log, "learner up", 90)
        for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGTERM, signal.SIGTERM, signal.SIGINT,
                    signal.SIGTERM, signal.SIGINT, signal.SIGINT):  # fmt: skip
            proc.send_signal(sig)
        code = proc.wait(60)
    finally:
        kill(proc)
    assert code == 0, log.read_text()[-3000:]


@pytest.mark.timeout(30)
def test_a_supervisor_is_interrupted_once_then_ignores_signals() -> None:
    previous = {sig: signal.getsignal(sig) for sig in SIGNALS}
    try:
        for sig in SIGNALS:
            signal.signal(sig, interrupt_once)
        with pytest.raises(KeyboardInterrupt):
            signal.raise_signal(signal.SIGTERM)
        # while it stops its children: a burst of signals changes nothing
        for _ in range(100):
            signal.raise_signal(signal.SIGINT)
            signal.raise_signal(signal.SIGTERM)
        assert all(signal.getsignal(sig) is ignore_stop_signals for sig in SIGNALS)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
