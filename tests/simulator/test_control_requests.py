"""Control requests from the network: checked in full and done before the reply, refused with a
reason otherwise, and never fatal (an open used to be acknowledged before its track loaded)."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import pytest

from protocol.codec import encode
from protocol.keys import Keys, is_eval_env_id
from protocol.messages import (
    Command,
    ControlOp,
    EnvControl,
    EnvControlReply,
    Frame,
    Message,
    RunDone,
)
from services.simulator.control import MAX_EVAL_ENVS, Refused, check_open
from services.simulator.core import SimulatorCore
from services.simulator.node import answer_control
from services.simulator.settings import resolve
from services.simulator.world import named_world

BASE = named_world("default")
TRACKS = {"straight", "zero", "slalom"}


def test_a_known_track_and_bounded_overrides_give_the_world() -> None:
    (world,), period = check_open("eval-r0-c1", "zero",
                                  {"scene": "inverted", "motor_gains": [1, 0.5]},
                                  base=BASE, tracks=TRACKS, open_envs=[])  # fmt: skip
    assert period == 0 and world.scene == "inverted" and world.motor_gains == (1.0, 0.5)


@pytest.mark.parametrize(
    ("env", "track", "overrides", "says"),
    [
        ("eval-0", "nowhere", {}, "unknown track"),
        ("eval-0", "/etc/passwd", {}, "unknown track"),
        ("eval-0", "services/simulator/tracks/zero.json", {}, "unknown track"),
        ("eval-0", "zero", {"gravity": 3}, "unknown world override"),
        ("eval-0", "zero", {"substeps": 10**9}, "at most 100"),
        ("eval-0", "zero", {"latency_steps": 10**6}, "at most 20"),
        ("eval-0", "zero", {"motor_gains": [1, 1e300]}, "at most 10"),
        ("eval-0", "zero", {"scene": "disco"}, "unknown scene"),
        ("eval-0", "zero", {"wheel_noise": -1}, "must be >= 0"),
        ("train", "zero", {}, "the training env is mine"),
        ("train-1", "zero", {}, "the training env is mine"),
        ("robot", "zero", {}, "starts with 'eval-'"),
    ],
)
def test_a_bad_open_is_refused_with_the_reason(
    env: str, track: str, overrides: dict[str, Any], says: str
) -> None:
    with pytest.raises(Refused, match=says):
        check_open(env, track, overrides, base=BASE, tracks=TRACKS, open_envs=[])


def test_envs_open_at_once_are_bounded_but_a_reopen_replaces() -> None:
    full = [f"eval-{i}" for i in range(MAX_EVAL_ENVS)]
    with pytest.raises(Refused, match="envs open already"):
        check_open("eval-new", "zero", {}, base=BASE, tracks=TRACKS, open_envs=full)
    check_open("eval-3", "zero", {}, base=BASE, tracks=TRACKS, open_envs=full)


def test_eval_env_ids() -> None:
    assert is_eval_env_id("eval-r1-c0") and is_eval_env_id("eval-v12")
    assert not any(map(is_eval_env_id, ["eval-", "train", "eval-a/b", "x-eval-1", 3]))


def make_core(tmp_path: Path | None = None) -> tuple[SimulatorCore, list[Message]]:
    sent: list[Message] = []
    settings = resolve({"experiment": {"train_steps": 5, "seed": 1}})
    core = SimulatorCore(Keys("ctl"), settings, tmp_path, logging.getLogger("test"), sent.append)
    return core, sent


def ask(core: SimulatorCore, request: EnvControl | bytes, sent: list[Message]) -> EnvControlReply:
    """The node's answer to a query's payload, and what it publishes after the reply."""
    raw = request if isinstance(request, bytes) else encode(request)
    reply, after = answer_control(core, raw)
    sent.extend(after)
    return reply


def op(kind: ControlOp, env: str, track: str = "zero", **kw: Any) -> EnvControl:
    return EnvControl(op=kind, env=env, track=track, overrides=kw.pop("overrides", {}),
                      seed=kw.pop("seed", 3), from_seq=kw.pop("from_seq", 0))  # fmt: skip


def test_refusals_are_counted_and_the_service_goes_on() -> None:
    core, sent = make_core()
    for request in (op("open", "eval-0", "no-such-track"), op("open", "eval-0", "../../x.json"),
                    op("open", "eval-0", overrides={"substeps": 10**8}),
                    op("close", "eval-9"), op("replay", "train"), op("open", "train")):  # fmt: skip
        reply = ask(core, request, sent)
        assert not reply.ok and reply.error, request
    malformed = ask(core, b"not a request", sent)
    assert not malformed.ok and malformed.error == "malformed request"
    assert core.rejects.as_dict()["control_refused"] == 6
    assert "eval-0" not in core.envs and sent == []
    # and a good request afterwards is served; its first frame follows the reply
    reply, after = core.on_control(op("open", "eval-0"))
    assert reply.ok, reply
    frames = [m for m in after if isinstance(m, Frame)]
    assert [f.seq for f in frames] == [0] and frames[0].first and frames[0].env == "eval-0"
    assert "eval-0" in core.envs
    # a close of it is served too
    assert core.on_control(op("close", "eval-0")) == (EnvControlReply("eval-0", True, ""), [])
    assert "eval-0" not in core.envs


def test_an_open_replies_only_once_its_env_has_started(monkeypatch: pytest.MonkeyPatch) -> None:
    core, sent = make_core()

    def broken(*_: Any, **__: Any) -> None:
        raise RuntimeError("track file vanished")

    monkeypatch.setattr("services.simulator.runner.Simulation", broken)
    reply = ask(core, op("open", "eval-0"), sent)
    assert not reply.ok and "RuntimeError" in reply.error
    assert "eval-0" not in core.envs and sent == []
    assert core.rejects.as_dict() == {"control_refused": 1}


def test_run_done_is_believed_only_after_the_schedule() -> None:
    core, _ = make_core()
    done = RunDone(ok=True, reason="complete", results_path="")
    core.on_done(done)
    assert not core.done and core.rejects.as_dict() == {"premature_done": 1}
    core.on_alive("learner", True)
    core.on_alive("evaluator", True)
    assert core.started
    runner = core.envs["train"]
    core.on_done(done)
    assert not core.done
    while not runner.done:
        assert runner.pending is not None
        core.on_command("train", Command.of("train", runner.pending.seq, 1, 0))
    core.on_done(done)
    assert core.done and core.rejects.as_dict() == {"premature_done": 2}
