"""The schedule the learner and the evaluator expect is the one the simulator runs.

They resolve the document with ``services.common.schedule`` alone; the simulator checks and
normalises the same schedule against its world. The sub-task events its training runners
publish must fit what the evaluator expects, overrides included (``motor_gains = [1, 0.5]``
in the file runs as ``[1.0, 0.5]``), from the user's file and from the resolved document that
``trackshift up`` writes for the services.
"""

from __future__ import annotations

import logging
import tomllib
from typing import Any

import pytest

from protocol.codec import decode, encode
from protocol.keys import Keys, train_env_id
from protocol.messages import SubtaskEvent
from services.common.config_file import check_document
from services.common.schedule import SCHEDULE_NAMES
from services.common.schedule_facts import ScheduleFacts, schedule_facts
from services.evaluator.consistency import check_event
from services.learner.settings import resolve as resolve_learner
from services.simulator.core import SimulatorCore
from services.simulator.settings import resolve as resolve_sim
from trackshift.experiment import resolve_experiment

USER = """
[experiment]
schedule = "mine"
[schedules.mine]
subtasks = [
  { track = "straight", steps = 4, overrides = { motor_gains = [1, 0.5], camera_noise = 8 } },
  { track = "straight", steps = 6, overrides = { latency_steps = 2, crossed_wheels = true } },
  { track = "straight", steps = 4, overrides = { scene = "inverted", wheel_bias = 0 } },
  { track = "straight", steps = 6, overrides = { camera_noise = 4, mix_period = 1, mix = [{},
    { motor_gains = [1, 0.5] }] } },
]
"""

DOCS: dict[str, dict[str, Any]] = {
    **{name: {"experiment": {"schedule": name, "train_steps": 4}} for name in SCHEDULE_NAMES},
    "user": check_document(tomllib.loads(USER)),
}


def run_events(doc: dict[str, Any]) -> dict[str, list[SubtaskEvent]]:
    """Every training env's sub-task events, as they arrive over the wire."""
    settings = resolve_sim(doc)
    core = SimulatorCore(Keys("agree"), settings, None, logging.getLogger("test.agree"),
                         lambda _msg: None)  # fmt: skip
    out = {}
    for i in range(settings.train_envs):
        runner = core.train_runner(i)
        messages = runner.start()
        while not runner.done:
            messages += runner.apply(0)
        out[train_env_id(i)] = [
            decode(encode(m), SubtaskEvent) for m in messages if isinstance(m, SubtaskEvent)
        ]
    return out


def assert_fit(facts: ScheduleFacts, events: dict[str, list[SubtaskEvent]]) -> None:
    for env, got in events.items():
        assert [(e.kind, e.index) for e in got] == [
            *((kind, i) for i in range(facts.count) for kind in ("start", "end")),
            ("schedule_done", facts.count - 1),
        ]
        for e in got:
            want = facts.subtasks[e.index]
            assert (e.track, e.steps, e.overrides) == (want.track, want.steps, want.overrides)
            assert e.count == facts.count
            if env == train_env_id(0):  # the evaluator checks the first env's events
                assert check_event(facts, e) is None, e


@pytest.mark.parametrize("envs", [1, 2])
@pytest.mark.parametrize("name", list(DOCS))
def test_the_simulators_events_are_what_the_others_expect(name: str, envs: int) -> None:
    doc = {**DOCS[name], "experiment": {**DOCS[name]["experiment"], "train_envs": envs}}
    resolved = resolve_experiment(doc).document  # what config.json holds
    for sim_doc in (doc, resolved):
        events = run_events(sim_doc)
        for facts_doc in (doc, resolved):
            facts = schedule_facts(facts_doc)
            assert_fit(facts, events)
            learned = sum(e.steps for e in events["train"] if e.kind == "end")
            assert resolve_learner(facts_doc).total_steps == envs * learned


def test_the_user_schedules_overrides_run_as_the_worlds_values() -> None:
    events = run_events(DOCS["user"])["train"]
    starts = [e.overrides for e in events if e.kind == "start"]
    assert starts == [
        {"motor_gains": [1.0, 0.5], "camera_noise": 8.0},
        {"latency_steps": 2, "crossed_wheels": True},
        {"scene": "inverted", "wheel_bias": 0.0},
        {"camera_noise": 4.0, "mix_period": 1, "mix": [{}, {"motor_gains": [1.0, 0.5]}]},
    ]
