"""Checkpoints of environment instances: an :class:`EnvRunner` to a state file and back, exactly.

A restarted simulator loads the training env from here and re-applies the logged actions that
came after it, so it continues bit for bit where the killed one stopped (lockstep determinism).
The runner is stored as data (:meth:`EnvRunner.to_data`) in the run's one state format
(:mod:`services.common.statefile`): the track by name and a digest of its geometry, the world's
fields, the pymunk body's pose and velocities, RNG states, counters and the pending frame as the
wire encodes it. The rendered floor (large, derived from the track) is not stored: it is rebuilt
from the track, the process's cached one when the same track was loaded before.
"""

from __future__ import annotations

from pathlib import Path

from services.common import statefile
from services.simulator.runner import EnvRunner

KIND = "simulator"
"""The state files' ``kind``."""

_REFUSED: tuple[type[Exception], ...] = (*statefile.RESTORE_ERRORS, OSError)
"""What a tree of the wrong shape raises here (OSError: a track file that cannot be read)."""


def dump_runner(runner: EnvRunner) -> bytes:
    """The runner (its simulation, RNG, counters and pending frame) as a state file's bytes."""
    return statefile.dumps(KIND, runner.to_data())


def load_runner(data: bytes, label: str) -> EnvRunner:
    """Inverse of :func:`dump_runner`.

    :param label: the file's name in messages.
    :raises StateFileError: not a simulator checkpoint of this format, damaged, or made on a
        track that has changed since.
    """
    tree = statefile.loads(data, KIND, label)
    try:
        return EnvRunner.from_data(tree)
    except _REFUSED as exc:  # a ProtocolError (the pending frame) is a ValueError
        raise statefile.refuse(label, f"not a usable simulator checkpoint ({exc})") from None


def read_runner(path: Path) -> EnvRunner:
    """:func:`load_runner` of the file at ``path``.

    :raises StateFileError: as :func:`load_runner`, or the file cannot be read.
    """
    label = statefile.label_of(path)
    return load_runner(statefile.read_bytes(path, label), label)
