"""How fast a run learns to keep the line in each phase, read off its training episodes.

The paper claims that the CL methods "converge faster" and "adapt faster after a shift". Its
figures show this as the running score; here it is one number per phase that the committed
``episodes.csv`` gives exactly: the **hold step**, the training steps from the phase's onset until
the robot has first kept the line for ``HOLD_STEPS`` consecutive steps (the phase's first episode
that reached that length; it must stay below one pass along the straight, 3,100-3,900 steps,
after which the open track ends the episode), and the **line losses before** it. Phase 1
measures convergence; phases 2..n measure adaptation to the new sub-task. A phase that never
held has no hold step (the tables count the runs that held) and all its line losses count as
"before".
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from trackshift.report.runs import Episode, Run

HOLD_STEPS = 1000
"""Consecutive training steps on the line that count as having learned the phase."""


@dataclass(frozen=True)
class PhaseHold:
    """One phase of one run."""

    hold_step: int | None
    """Steps from the phase's onset until ``HOLD_STEPS`` steps on the line were first done."""
    losses_before: int
    """Line losses (terminated episodes) of the phase before the hold, or all of them."""


def phase_holds(
    episodes: Sequence[Episode], phase_starts: Sequence[int], hold: int = HOLD_STEPS
) -> list[PhaseHold]:
    """:class:`PhaseHold` of each phase.

    :param episodes: the run's training episodes in order (``episodes.csv``); an episode belongs
        to the phase its ``subtask`` names (a sub-task onset ends the episode running then).
    :param phase_starts: the training step at which each phase starts.
    :param hold: steps on the line that count as having learned the phase.
    """
    out = []
    for t, start in enumerate(phase_starts):
        losses = 0
        hold_step = None
        for e in episodes:
            if e.subtask != t:
                continue
            if e.length >= hold:
                hold_step = e.start_step - start + hold
                break
            if e.end == "terminated":
                losses += 1
        out.append(PhaseHold(hold_step, losses))
    return out


def run_holds(run: Run, hold: int = HOLD_STEPS) -> list[PhaseHold] | None:
    """:func:`phase_holds` of a reported run, or None when it has no ``episodes.csv``."""
    if run.episodes is None:
        return None
    starts, step = [], 0
    for s in run.subtasks:
        starts.append(step)
        step += int(s["train_steps"])
    return phase_holds(run.episodes, starts, hold)
