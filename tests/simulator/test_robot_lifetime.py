"""A Robot's pymunk objects must be freeable in any order, at any time, on any thread.

pymunk frees a Space, a Body and a Shape with three independent finalisers. The Space's one
collects raw pointers to its shapes and bodies and removes them one C call at a time; the Body
and the Shape are cyclic garbage (each holds its own cffi handle) when their Space dies by
reference count, so a collection that lands inside the Space's finaliser (another thread's, while
a C call has released the GIL) freed them under it and Chipmunk aborted the whole process:
"Cannot remove a body that was not added to the space". The Robot now detaches its body and shape
before letting go of them (services/simulator/robot.py, module doc).

An abort kills the interpreter, so the scenarios run in a subprocess.
"""

from __future__ import annotations

import copy
import pickle
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from services.simulator.robot import Robot

ROOT = Path(__file__).resolve().parents[2]

_COLLECT_AT_EVERY_CALL = textwrap.dedent(
    """
    import gc
    import pymunk._callbacks, pymunk.body, pymunk.shapes, pymunk.space
    from services.simulator.robot import Robot

    class State:
        armed, calls, target = False, 0, 0
        names = set()

    class CollectBefore:
        # Stands for pymunk's cffi ``lib`` in one pymunk module (the finalisers look it up there
        # at each call): runs a full collection before the target-th C call once armed, as a
        # collection on another thread does while a C call has released the GIL.
        def __init__(self, lib):
            self._lib = lib

        def __getattr__(self, name):
            f = getattr(self._lib, name)
            if type(f).__name__ != "builtin_function_or_method":
                return f  # constants and callback pointers pass through

            def call(*args):
                if State.armed:
                    State.calls += 1
                    State.names.add(name)
                    if State.calls == State.target:
                        gc.collect()
                return f(*args)

            return call

    for module, attr in (
        (pymunk.space, "lib"),
        (pymunk.body, "lib"),
        (pymunk.shapes, "cp"),
        (pymunk._callbacks, "lib"),
    ):
        setattr(module, attr, CollectBefore(getattr(module, attr)))

    def drop(target, how):
        robot = Robot()
        robot.place(0.1, 0.2, 0.3)
        robot.drive([0.1] * 5, [0.2] * 5, 0.02)
        if how == "cycle":
            robot.me = robot  # freed by the cyclic GC, not by reference count
        elif how == "close":
            robot.close()
        gc.collect()
        gc.disable()  # the only collections are the injected ones (and the last one)
        State.armed, State.calls, State.target = True, 0, target
        del robot
        gc.collect()
        State.armed = False
        gc.enable()
        return State.calls

    for how in ("drop", "cycle", "close"):
        n = drop(0, how)  # no injection: counts the C calls of the teardown
        for target in range(1, n + 1):
            drop(target, how)
        print(how, n, flush=True)
    print("names", " ".join(sorted(State.names)))
    print("ok", flush=True)
    """
)

_COLLECT_ON_ANOTHER_THREAD = textwrap.dedent(
    """
    import gc, sys, threading
    from services.simulator.robot import Robot

    sys.setswitchinterval(1e-4)
    stop = threading.Event()

    def collector():
        while not stop.is_set():
            gc.collect()

    thread = threading.Thread(target=collector, daemon=True)
    thread.start()
    for _ in range(N):
        robot = Robot()
        robot.drive([0.1], [0.2], 0.02)
        del robot
    stop.set()
    thread.join()
    print("ok", flush=True)
    """
)


def _run(script: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-c", script],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )


def _explain(proc: subprocess.CompletedProcess[str]) -> str:
    return f"exit {proc.returncode}\nstdout:\n{proc.stdout[-2000:]}\nstderr:\n{proc.stderr[-2000:]}"


def test_a_collection_at_any_c_call_of_the_teardown_does_not_abort() -> None:
    # Deterministic: every C call pymunk makes while a Robot's objects are freed gets a full
    # collection in front of it. The old Robot aborted (or segfaulted) at several of them.
    proc = _run(_COLLECT_AT_EVERY_CALL)
    assert proc.returncode == 0 and proc.stdout.endswith("ok\n"), _explain(proc)
    lines = dict(line.split(" ", 1) for line in proc.stdout.splitlines() if " " in line)
    names = set(lines["names"].split())
    # The interception reached all three pymunk finalisers (else this test would prove nothing).
    assert {"cpSpaceFree", "cpBodyFree", "cpShapeFree", "cpSpaceEachBody"} <= names, names
    assert all(int(lines[how]) >= 8 for how in ("drop", "cycle", "close")), lines


def test_robots_dropped_while_another_thread_collects_do_not_abort() -> None:
    # The natural form of the race (probabilistic: the old Robot aborted in most runs of this).
    proc = _run(_COLLECT_ON_ANOTHER_THREAD.replace("range(N)", "range(10_000)"))
    assert proc.returncode == 0 and proc.stdout.endswith("ok\n"), _explain(proc)


def test_close_detaches_body_and_shape_once() -> None:
    robot = Robot()
    robot.drive([0.1], [0.2], 0.02)
    robot.close()
    assert robot.body.space is None and robot.shape.space is None
    assert not robot.space.bodies and not robot.space.shapes
    robot.close()  # idempotent
    with pytest.raises(TypeError):
        robot.drive([0.1], [0.2], 0.02)


def test_dropping_a_robot_detaches_what_it_held() -> None:
    robot = Robot()
    space, body, shape = robot.space, robot.body, robot.shape
    del robot
    assert body.space is None and shape.space is None and not space.bodies


@pytest.mark.parametrize("clone", [copy.copy, copy.deepcopy, pickle.dumps])
def test_a_robot_cannot_be_cloned(clone) -> None:
    # A copy would share the space, and the first of the two to die would detach its body.
    with pytest.raises(TypeError, match="cannot be copied"):
        clone(Robot())
