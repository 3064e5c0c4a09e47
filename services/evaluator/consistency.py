"""Whether a sub-task event, a policy announcement or a snapshot fits what the evaluator knows.

Pure logic. The evaluator knows the schedule from the experiment document
(:class:`services.common.schedule_facts.ScheduleFacts`), so a message that contradicts it cannot
be the simulator's or the learner's and is refused (counted) instead of changing what is scored.
Each check returns None when the message fits, else a short reason for the log.
"""

from __future__ import annotations

from collections.abc import Mapping

from protocol.keys import TRAIN_ENV
from protocol.messages import PolicyAnnounce, PolicySnapshot, SubtaskEvent
from services.common.schedule import plain
from services.common.schedule_facts import ScheduleFacts
from services.evaluator.plan import Cell
from services.policy.greedy import GreedyPolicy
from services.policy.snapshot import SnapshotError


def check_event(facts: ScheduleFacts, event: SubtaskEvent) -> str | None:
    """A training env's sub-task event against the schedule: index, track, steps, overrides,
    count and the env step it happened at."""
    if event.env != TRAIN_ENV:
        return f"env {event.env!r}"
    if event.count != facts.count:
        return f"count {event.count}, the schedule has {facts.count}"
    last = facts.count - 1
    if event.kind == "schedule_done":
        index, at = last, facts.start_step(facts.count)
    elif event.kind in ("start", "end"):
        index = event.index
        if not 0 <= index <= last:
            return f"index {index} outside the schedule"
        at = facts.start_step(index + (event.kind == "end"))
    else:
        return f"kind {event.kind!r}"
    sub = facts.subtasks[index]
    if event.index != index:
        return f"index {event.index}, expected {index}"
    if event.track != sub.track:
        return f"sub-task {index} track {event.track!r}, expected {sub.track!r}"
    if event.steps != sub.steps:
        return f"sub-task {index} steps {event.steps}, expected {sub.steps}"
    if plain(event.overrides) != plain(sub.overrides):
        return f"sub-task {index} overrides {event.overrides!r}, expected {sub.overrides!r}"
    if event.at_step != at:
        return f"{event.kind} of sub-task {index} at step {event.at_step}, expected {at}"
    return None


def check_announce(
    facts: ScheduleFacts, ann: PolicyAnnounce, rows: Mapping[int, int]
) -> str | None:
    """A policy announcement against the schedule and the policies accepted so far (``rows``:
    matrix row -> version; row i + 1 is the policy frozen after sub-task i)."""
    if ann.reason == "initial":
        if (ann.version, ann.step, ann.subtask) != (0, 0, -1):
            return "an initial policy is version 0 at step 0, sub-task -1"
        return None
    if not 0 <= ann.subtask < facts.count:
        return f"sub-task {ann.subtask} outside the schedule"
    if ann.reason == "subtask_end":
        want = facts.end_step(ann.subtask)
        if ann.step != want:
            return f"sub-task {ann.subtask} ends at step {want}, not {ann.step}"
        known = rows.get(ann.subtask + 1)
        if known is not None and known != ann.version:
            return f"sub-task {ann.subtask}'s policy is version {known}, not {ann.version}"
        return None
    if ann.reason == "periodic":
        low, high = facts.end_step(ann.subtask - 1), facts.end_step(ann.subtask)
        if not low <= ann.step <= high:
            return f"step {ann.step} is not within sub-task {ann.subtask} ({low}..{high})"
        return None
    return f"reason {ann.reason!r} is not evaluated"


def snapshot_problem(ann: PolicyAnnounce, snap: PolicySnapshot) -> str | None:
    """A fetched snapshot against its announcement: the same version, kind, step, sub-task and
    reason, and weights that rebuild the policy its metadata describes. Checked here, once, so
    that a malformed, damaged or hostile snapshot (or one of another format) is refused with the
    announcement instead of failing when its evaluation starts.

    :param ann: the announcement.
    :param snap: the snapshot fetched for it.
    """
    theirs = (snap.version, snap.kind, snap.step, snap.subtask, snap.reason)
    ours = (ann.version, ann.kind, ann.step, ann.subtask, ann.reason)
    if theirs != ours:
        return f"the snapshot is {theirs}, the announcement {ours}"
    try:
        GreedyPolicy.from_snapshot(snap.kind, snap.metadata, snap.weights, seed=0)
    except SnapshotError as exc:
        return f"the snapshot does not rebuild: {exc}"
    return None


def snapshot_matches(ann: PolicyAnnounce, snap: PolicySnapshot) -> bool:
    """Whether :func:`snapshot_problem` finds nothing.

    :param ann: the announcement.
    :param snap: the snapshot fetched for it.
    """
    return snapshot_problem(ann, snap) is None


def snapshot_fits_cell(cell: Cell, snap: PolicySnapshot) -> bool:
    """The snapshot is the policy a cell evaluates: row 0 the initial one, row i + 1 the one
    frozen after sub-task i, a curve point the periodic one of its sub-task and step."""
    if snap.version != cell.version:
        return False
    if cell.row < 0:
        return (snap.reason, snap.subtask, snap.step) == ("periodic", cell.column, cell.at_step)
    if cell.row == 0:
        return snap.reason == "initial"
    return (snap.reason, snap.subtask) == ("subtask_end", cell.row - 1)
