"""A trained policy out of a run: :func:`load_policy` and the :class:`Policy` it returns.

A run's learner writes every policy it freezes to ``snapshots/v<version>.snap`` (the initial one is
v0, then one at each sub-task's end). Such a file is read
as data: decoded and validated as a ``PolicySnapshot`` message (``protocol.codec``), its weights
checked in full, checksum included, by :meth:`GreedyPolicy.from_snapshot` (the evaluator's own
path), never unpickled.

The policy acts greedily (epsilon = 0) on the gymnasium env's observations, the (5, 100, 3) uint8
camera frames ``env.reset()`` and ``env.step()`` return. A deep policy stacks its last frames, so
call :meth:`Policy.reset` whenever the env is reset. A Q-table's state is the deviation d, which
it measures on the frame with the scene's polarity and threshold as the simulator does
(``services.simulator.camera.detect_left_edge``): give ``load_policy`` the scene the env shows.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from protocol.codec import decode
from protocol.errors import ProtocolError
from protocol.messages import PolicySnapshot
from services.policy.greedy import GreedyPolicy
from services.policy.observation import Observation
from services.policy.snapshot import SnapshotError
from services.simulator.scenes import Scene, get_scene
from trackshift.run.rundir import SNAPSHOTS

SNAPSHOT_FILE = re.compile(r"v(\d+)\.snap")
"""A snapshot's file name in ``snapshots/``: ``v`` and its version (the learner writes 5 digits)."""


class PolicyLoadError(ValueError):
    """A policy cannot be loaded: no such run directory or file, no such version, or a snapshot
    that does not decode or rebuild. The message names the path and the versions there are.

    :param message: what went wrong, with the path.
    :param path: the run directory or file asked for.
    :param versions: the versions found there (empty for a single file or none).
    """

    def __init__(self, message: str, path: Path, versions: tuple[int, ...] = ()) -> None:
        super().__init__(message)
        self.path = path
        """The run directory or snapshot file asked for."""
        self.versions = versions
        """The snapshot versions the run directory holds."""


class Policy:
    """A frozen policy acting greedily on the gymnasium env's observations.

    Made by :func:`load_policy`. Call :meth:`act` on every observation, and :meth:`reset` after
    every ``env.reset()`` (a new policy starts on an episode's first frame).

    :param greedy: the policy rebuilt from the snapshot.
    :param snapshot: the snapshot it was rebuilt from.
    :param path: the snapshot file.
    :param scene: the scene whose polarity a Q-table measures d with.
    """

    def __init__(
        self, greedy: GreedyPolicy, snapshot: PolicySnapshot, path: Path, scene: Scene
    ) -> None:
        self._greedy = greedy
        self._scene = scene
        self._first = True
        self.path = path
        """The snapshot file."""
        self.version = snapshot.version
        """The policy version (0: the untrained policy)."""
        self.kind = snapshot.kind
        """``"qtable"`` or ``"dqn"``."""
        self.step = snapshot.step
        """The learner's training step when the policy was frozen."""
        self.subtask = snapshot.subtask
        """The sub-task (0-based) it was frozen after, or -1 (the initial policy)."""
        self.reason = snapshot.reason
        """Why it was frozen (``initial``, ``subtask_end``, ``periodic``, ``final``)."""
        self.metadata: dict[str, Any] = dict(snapshot.metadata)
        """The snapshot's metadata (algorithm, state encoder)."""

    def __repr__(self) -> str:
        return (
            f"Policy(version={self.version}, kind={self.kind!r}, step={self.step}, "
            f"path={str(self.path)!r})"
        )

    def reset(self) -> None:
        """Start a new episode: the next :meth:`act` gets its first frame."""
        self._first = True

    def act(self, observation: NDArray[np.uint8]) -> int:
        """The greedy action, 0..8, for one observation (ties broken by the seeded generator).

        :param observation: the env's (5, 100, 3) uint8 camera frame.
        :raises ValueError: not a (5, 100, 3) uint8 array.
        """
        obs = Observation(observation, None)  # refuses anything but a camera frame
        if self.kind == "qtable":
            from services.simulator.camera import detect_left_edge  # OpenCV: only a Q-table's

            obs = Observation(obs.image, detect_left_edge(obs.image, self._scene))
        if self._first:
            self._greedy.reset(obs)
            self._first = False
        return self._greedy.act(obs)


def snapshot_files(run_dir: Path) -> dict[int, Path]:
    """The snapshot files of a run directory by version (none: an empty dict).

    :param run_dir: the run directory.
    """
    folder = run_dir / SNAPSHOTS
    if not folder.is_dir():
        return {}
    found = {}
    for path in folder.iterdir():
        match = SNAPSHOT_FILE.fullmatch(path.name)
        if match and path.is_file():
            found[int(match.group(1))] = path
    return dict(sorted(found.items()))


def load_policy(
    run_dir_or_file: str | os.PathLike[str],
    version: int | None = None,
    *,
    scene: str = "default",
    seed: int = 0,
) -> Policy:
    """A trained policy from a run directory (its ``snapshots/``) or one snapshot file.

    :param run_dir_or_file: a run directory, or a ``.snap`` file.
    :param version: the policy version to load; None: the run's last one (the policy after the
        last sub-task of a finished run). For a file, None or the file's own version.
    :param scene: the scene the env shows (a Q-table measures d on the frame with its polarity;
        a deep policy does not use it).
    :param seed: seed of the generator that breaks ties between equal Q-values.
    :raises PolicyLoadError: the path does not exist or holds no snapshot, the version does not
        exist, or the snapshot does not decode, validate or rebuild; the message names the path
        and the versions there are.
    :raises ValueError: an unknown scene (the known ones listed).
    """
    path = Path(run_dir_or_file)
    the_scene = get_scene(scene)
    if version is not None and (type(version) is not int or version < 0):
        raise PolicyLoadError(f"version: expected an int >= 0, got {version!r}", path)
    if path.is_dir():
        files = snapshot_files(path)
        versions = tuple(files)
        if not files:
            raise PolicyLoadError(
                f"{path}: no snapshots/v*.snap here (is it a run directory? a run writes its "
                "policies to snapshots/ as it trains)",
                path,
            )
        chosen = versions[-1] if version is None else version
        if chosen not in files:
            raise PolicyLoadError(
                f"{path}: no policy version {chosen}; versions there: {_listed(versions)}",
                path,
                versions,
            )
        file = files[chosen]
    elif path.is_file():
        file, versions = path, ()
    else:
        raise PolicyLoadError(f"{path}: no such run directory or snapshot file", path)
    snap = _read_snapshot(file, path, versions)
    if version is not None and snap.version != version:
        raise PolicyLoadError(
            f"{file}: holds policy version {snap.version}, not {version}", path, versions
        )
    match = SNAPSHOT_FILE.fullmatch(file.name)
    if versions and match and int(match.group(1)) != snap.version:
        raise PolicyLoadError(
            f"{file}: holds policy version {snap.version}, its name says {match.group(1)}",
            path,
            versions,
        )
    try:
        greedy = GreedyPolicy.from_snapshot(snap.kind, snap.metadata, snap.weights, seed=seed)
    except SnapshotError as exc:
        raise PolicyLoadError(
            f"{file}: the snapshot does not rebuild: {exc}{_there(versions)}", path, versions
        ) from None
    return Policy(greedy, snap, file, the_scene)


def _read_snapshot(file: Path, path: Path, versions: tuple[int, ...]) -> PolicySnapshot:
    try:
        size = file.stat().st_size
        if size > PolicySnapshot.MAX_BYTES:  # refused unread
            raise ProtocolError("oversized", f"{size} bytes > {PolicySnapshot.MAX_BYTES}")
        return decode(file.read_bytes(), PolicySnapshot)
    except OSError as exc:
        raise PolicyLoadError(f"{file}: cannot be read ({exc.strerror})", path, versions) from None
    except ProtocolError as exc:
        raise PolicyLoadError(
            f"{file}: not a policy snapshot ({exc}){_there(versions)}", path, versions
        ) from None


def _listed(versions: tuple[int, ...]) -> str:
    return ", ".join(map(str, versions)) if versions else "none"


def _there(versions: tuple[int, ...]) -> str:
    return f"; versions there: {_listed(versions)}" if versions else ""
