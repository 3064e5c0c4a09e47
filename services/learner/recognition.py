"""Recognising a revisited setting (``[learner] recognise``): which earlier task a detected one is.

A two-window detector (``ks-image``, ``wasserstein``) re-references after each detection: the
next ``window`` kept samples, all of them from after the shift, form its new reference. Once
that window is full, the :class:`Recogniser` compares it with the reference of every earlier
task by the detector's own test (:meth:`TwoWindowDetector.nearest`). If the test cannot tell
it from one, the task is a return to that one: the learner calls the agent's
``on_subtask_revisit(task, earlier)``, and a method with a memory per task folds the new task's
partition into the earlier one's. Otherwise the reference is kept as the new task's. The
decision is ``window x thin`` steps after the detection (2,000 with ``wasserstein``'s defaults);
the epsilon reset and the new partition happen at the detection itself, as without recognition.
Task 0's reference is the one the detector takes at the start.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from services.learner.detectors.windows import TwoWindowDetector


class Recogniser:
    """The earlier tasks' references and the revisits found.

    :param detector: the learner's detector (its reference window and its test are read).
    """

    def __init__(self, detector: TwoWindowDetector) -> None:
        self.detector = detector
        self.references: dict[int, list[float]] = {}
        """Task -> its reference window (tasks found to be new ones only)."""
        self.pending: int | None = 0
        """The task whose reference is filling (task 0 from the start), None once decided."""
        self.revisits: list[tuple[int, int, int]] = []
        """(step, task, earlier task) of each return recognised."""

    def started(self, task: int) -> None:
        """A detection started ``task``: decide what it is once its reference is full."""
        self.pending = task

    def check(self, step: int) -> tuple[int, int | None] | None:
        """After each detector update: None while undecided; once the pending task's
        reference is full, (task, earlier) when it is a return to ``earlier``, (task, None)
        when it is new."""
        if self.pending is None or not self.detector.settled:
            return None
        task, self.pending = self.pending, None
        earlier = self.detector.nearest(self.references)
        if earlier is None:
            self.references[task] = list(self.detector.reference)
        else:
            self.revisits.append((step, task, earlier))
        return task, earlier

    def state_dict(self) -> dict[str, Any]:
        """Plain data: references as [task, samples] pairs."""
        return {
            "references": [[t, list(r)] for t, r in sorted(self.references.items())],
            "pending": self.pending,
            "revisits": [list(r) for r in self.revisits],
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore :meth:`state_dict`.

        :raises ValueError: a missing or mistyped entry, or a reference that is not a full
            window of the detector (named).
        """
        window = self.detector.window
        references: dict[int, list[float]] = {}
        raw = state.get("references")
        if not isinstance(raw, list):
            raise ValueError("recognition.references: expected a list")
        for pair in raw:
            if not (isinstance(pair, list) and len(pair) == 2 and _is_int(pair[0])):
                raise ValueError("recognition.references[]: expected [task, samples]")
            samples = pair[1]
            if not isinstance(samples, list) or len(samples) != window:
                raise ValueError(f"recognition.references[]: expected {window} samples")
            if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in samples):
                raise ValueError("recognition.references[]: samples must be numbers")
            references[pair[0]] = [float(v) for v in samples]
        pending = state.get("pending")
        if pending is not None and not _is_int(pending):
            raise ValueError(f"recognition.pending: expected a task or null, got {pending!r}")
        revisits = state.get("revisits")
        if not isinstance(revisits, list) or not all(
            isinstance(r, list) and len(r) == 3 and all(_is_int(v) for v in r) for r in revisits
        ):
            raise ValueError("recognition.revisits: expected [step, task, earlier] triples")
        self.references, self.pending = references, pending
        self.revisits = [(r[0], r[1], r[2]) for r in revisits]


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)
