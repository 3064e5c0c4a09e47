"""Exclusive locks on a run directory: one ``trackshift up`` and one process of each service
(simulator shard) per run directory at a time.

Two writers of one run directory would both resume from the same checkpoints and interleave
the simulator's action log. Each owner (``up``, ``simulator``, ``simulator-<k>``, ``learner``,
``evaluator``) holds ``RUN/.<owner>.lock`` with ``fcntl.flock`` for its whole life; the file
says who holds it (pid, command). The kernel drops a flock when its process dies, however it
dies, so a lock file left by a dead process blocks nobody: the next owner simply takes it.
The files are never removed (removing a lock file races with a process opening it).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import re
import sys
from pathlib import Path
from types import TracebackType
from typing import Any

_LOCK_NAME = re.compile(r"\.(up|simulator(-[0-9]+)?|learner|evaluator)\.lock")
_NO_LOCKING = (errno.ENOLCK, errno.EOPNOTSUPP, errno.EINVAL)
"""flock errors of a file system that does not lock (some network mounts): run unlocked."""


def lock_path(run_dir: Path, owner: str) -> Path:
    """Where ``owner``'s lock of ``run_dir`` lives."""
    return run_dir / f".{owner}.lock"


def is_lock_file(name: str) -> bool:
    """Whether a run directory entry's name is one of the owners' lock files."""
    return _LOCK_NAME.fullmatch(name) is not None


class RunDirInUse(Exception):
    """Another live process holds the lock; the message is the one line a user sees."""

    def __init__(self, run_dir: Path, owner: str, pid: int | None, same: bool) -> None:
        who = f"{'another' if same else 'a'} trackshift {owner}"
        held = f" (pid {pid})" if pid is not None else ""
        super().__init__(
            f"{run_dir} is in use by {who}{held}; wait for it or choose another run directory"
        )
        self.pid = pid


def _holder_pid(fd: int) -> int | None:
    """The pid a lock file names (None when unreadable, e.g. its holder is still writing it)."""
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        data: Any = json.loads(os.read(fd, 64 * 1024) or b"null")
    except (OSError, ValueError):
        return None
    pid = data.get("pid") if isinstance(data, dict) else None
    return pid if isinstance(pid, int) and not isinstance(pid, bool) else None


class RunLock:
    """``owner``'s exclusive lock of ``run_dir``, held from :meth:`acquire` to :meth:`release`
    (or the process's end).

    :param run_dir: the run directory (created when missing).
    :param owner: ``up`` or a service process name (``simulator-2``, ``learner``, ...).
    """

    def __init__(self, run_dir: Path, owner: str) -> None:
        self.run_dir = run_dir
        self.owner = owner
        self.path = lock_path(run_dir, owner)
        self.fd: int | None = None

    def acquire(self) -> RunLock:
        """Take the lock, or refuse at once.

        :raises RunDirInUse: a live process holds it.
        :raises OSError: the run directory or the lock file cannot be created.
        """
        self.run_dir.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            pid = _holder_pid(fd)
            os.close(fd)
            raise RunDirInUse(self.run_dir, self.owner, pid, same=True) from None
        except OSError as exc:
            if exc.errno not in _NO_LOCKING:
                os.close(fd)
                raise
            print(
                f"trackshift {self.owner}: warning: {self.path}: the file system does not lock "
                f"({exc.strerror}); a second {self.owner} on this run directory is not refused",
                file=sys.stderr,
            )
        record = {"pid": os.getpid(), "owner": self.owner, "command": sys.argv}
        with contextlib.suppress(OSError):  # the lock holds without its note
            os.ftruncate(fd, 0)
            os.pwrite(fd, (json.dumps(record) + "\n").encode(), 0)
        self.fd = fd
        return self

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)  # closing drops the flock
            self.fd = None

    def __enter__(self) -> RunLock:
        return self.acquire()

    def __exit__(
        self,
        _type: type[BaseException] | None,
        _value: BaseException | None,
        _tb: TracebackType | None,
    ) -> None:
        self.release()


def probe(run_dir: Path, owner: str) -> RunDirInUse | None:
    """Whether a live process holds ``owner``'s lock of ``run_dir``, without taking it or
    creating anything: the refusal to raise (``a trackshift <owner>``) or None."""
    try:
        fd = os.open(lock_path(run_dir, owner), os.O_RDONLY | os.O_CLOEXEC)
    except OSError:
        return None  # no lock file: nobody has held it
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return RunDirInUse(run_dir, owner, _holder_pid(fd), same=False)
    except OSError:
        return None
    finally:
        os.close(fd)
    return None
