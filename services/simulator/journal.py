"""What the simulator keeps so that any one service can be killed and the run still ends the same.

- :class:`ActionLog`: every action applied to the training env, one 9-byte record per step,
  written before the step. Records go straight to the file (no buffering in this process), so
  a SIGKILL loses none.
- checkpoints of the training env every ``checkpoint_every`` steps, one file each.

A restarted simulator loads the newest checkpoint and re-applies the actions logged after it,
so it stands exactly where the killed one stood (lockstep is deterministic); a restarted learner
or evaluator asks for the frames after its own checkpoint, which :func:`regenerate` makes again
from an older checkpoint and the log (``EnvControl`` op ``replay``). Both re-apply the log with
:func:`replay_actions`, so a resumed env and a replay cannot disagree on a frame.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from protocol.actions import N_ACTIONS
from services.common import statefile
from services.common.files import atomic_write_bytes
from services.simulator.checkpoint import dump_runner, read_runner
from services.simulator.runner import EnvRunner, Message

_RECORD = struct.Struct("<qB")  # frame seq answered, action index
ACTION_LOG = "sim-actions.log"
"""The action log's file name in the state directory."""


class ActionLog:
    """Append-only (seq, action) records.

    :param path: the log file; created when missing.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)

    def append(self, seq: int, action: int) -> None:
        os.write(self._fd, _RECORD.pack(seq, action))

    def close(self) -> None:
        os.close(self._fd)

    @staticmethod
    def read(path: Path) -> list[tuple[int, int]]:
        """The records of a log; a torn last record (killed mid-write) is ignored.

        :raises StateFileError: a record that no simulator writes (a negative seq, an action
            outside 0..8): the log is damaged, and nothing of it is applied.
        """
        try:
            data = path.read_bytes()
        except FileNotFoundError:
            return []
        n = len(data) // _RECORD.size
        records = [_RECORD.unpack_from(data, i * _RECORD.size) for i in range(n)]
        for i, (seq, action) in enumerate(records):
            if seq < 0 or action >= N_ACTIONS:
                problem = f"record {i} (seq {seq}, action {action}) is not a step of 0..8 actions"
                raise statefile.refuse(statefile.label_of(path), problem)
        return records


CHECKPOINT_GLOB = "sim-train-*.safetensors"
LEGACY_GLOB = "sim-train-*.ckpt"
"""The pickled checkpoints of older builds: refused, never read."""


def checkpoint_name(step: int, seq: int) -> str:
    """File name of the training env's checkpoint at ``step`` whose pending frame is ``seq``."""
    return f"sim-train-{step:09d}-{seq:09d}.safetensors"


def checkpoint_position(path: Path) -> tuple[int, int] | None:
    """(step, pending frame seq) of a checkpoint named by :func:`checkpoint_name`, None for a
    file of another name."""
    parts = path.stem.split("-")
    if len(parts) == 4 and parts[2].isdigit() and parts[3].isdigit():
        return int(parts[2]), int(parts[3])
    return None


def _checkpoints(state_dir: Path) -> list[tuple[int, int, Path]]:
    """The training env's checkpoints as (pending frame seq, step, path), by seq.

    :raises StateFileError: the directory holds an older build's pickled checkpoint.
    """
    for legacy in sorted(state_dir.glob(LEGACY_GLOB)):
        statefile.refuse_legacy(legacy)
    found = []
    for path in state_dir.glob(CHECKPOINT_GLOB):
        position = checkpoint_position(path)
        if position is not None:
            found.append((position[1], position[0], path))
    return sorted(found)


def latest_checkpoint(state_dir: Path) -> Path | None:
    """The newest training-env checkpoint, or None."""
    found = _checkpoints(state_dir)
    return found[-1][2] if found else None


def latest_position(state_dir: Path) -> tuple[int, int] | None:
    """(step, pending frame seq) of the newest training-env checkpoint in ``state_dir`` (which
    may not exist), or None."""
    found = _checkpoints(state_dir) if state_dir.is_dir() else []
    return (found[-1][1], found[-1][0]) if found else None


def write_checkpoint(state_dir: Path, runner: EnvRunner) -> Path:
    """Write the training env's checkpoint (atomically): one file per checkpoint, named by its
    step and pending frame, so that with the whole action log any frame of the run can be made
    again (:func:`regenerate`), for a peer however far behind it restarts.

    :returns: the file written.
    """
    seq = runner.pending.seq if runner.pending is not None else runner.seq
    path = state_dir / checkpoint_name(runner.step_count, seq)
    atomic_write_bytes(path, dump_runner(runner))
    return path


@dataclass(frozen=True)
class Replayed:
    """What :func:`replay_actions` made."""

    messages: list[Message]
    """The frames and sub-task events from the wanted seq on, in publication order."""
    jump: tuple[int, int] | None
    """(pending frame seq, logged seq) where the log skips frames and the replay stopped; None
    when it did not."""


def replay_actions(
    runner: EnvRunner,
    records: Iterable[tuple[int, int]],
    from_seq: int = 0,
    upto_seq: int | None = None,
) -> Replayed:
    """Re-apply the logged actions to ``runner`` (loaded from a checkpoint), in place.

    Records written before the checkpoint (seq below its pending frame) are skipped; the replay
    stops at the first record that does not answer the pending frame (the log jumps), when the
    runner's schedule is done, or once the pending frame reaches ``upto_seq``.

    :param runner: the checkpoint's runner; it ends where the replay stopped.
    :param records: the action log's (seq, action) records, in order.
    :param from_seq: the first frame wanted: the checkpoint's pending frame and each step's
        messages are kept from there on (0: all of them).
    :param upto_seq: stop once the pending frame is this one (None: apply the whole log).
    """
    out: list[Message] = []
    if runner.pending is not None and runner.pending.seq >= from_seq:
        out.append(runner.pending)
    for seq, action in records:
        pending = runner.pending
        if pending is None or (upto_seq is not None and pending.seq >= upto_seq):
            break
        if seq < pending.seq:
            continue  # written before the checkpoint was
        if seq != pending.seq:
            return Replayed(out, (pending.seq, seq))
        messages = runner.apply(action)
        if pending.seq + 1 >= from_seq:
            out += messages
    return Replayed(out, None)


def regenerate(state_dir: Path, from_seq: int, upto_seq: int) -> list[Message]:
    """The training env's messages from frame ``from_seq`` to ``upto_seq``, made again.

    Lockstep is deterministic: the newest checkpoint at or before ``from_seq`` and the logged
    actions after it give back exactly the frames and sub-task events that were published, so a
    peer that restarts from an old checkpoint of its own can catch up however far behind it is.

    :raises ValueError: no checkpoint reaches back to ``from_seq``, or the log jumps or ends
        before ``upto_seq``; a `StateFileError` (one) when the checkpoint or the log is damaged.
    """
    older = [path for seq, _, path in _checkpoints(state_dir) if seq <= from_seq]
    if not older:
        raise ValueError(f"no checkpoint of the train env reaches back to frame {from_seq}")
    runner = read_runner(older[-1])
    replayed = replay_actions(runner, ActionLog.read(state_dir / ACTION_LOG), from_seq, upto_seq)
    if replayed.jump is not None:
        at, seq = replayed.jump
        raise ValueError(f"the action log jumps from frame {at} to {seq}")
    end = runner.pending
    if end is not None and end.seq < upto_seq:
        # Served short, the peer would wait for frames that never come.
        raise ValueError(f"the action log ends at frame {end.seq}, before frame {upto_seq} "
                         "(lost or truncated)")  # fmt: skip
    return replayed.messages
