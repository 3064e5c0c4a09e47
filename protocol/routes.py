"""Where a published message goes: its key is a function of the message alone.

So a service's core says only what to send, and its node (or the in-process runner) where;
queries' requests and replies (`EnvControl`, `EnvControlReply`, `PolicySnapshot`) are not
published and have no route.
"""

from __future__ import annotations

from protocol.keys import Keys
from protocol.messages import (
    Command,
    EvalResult,
    Frame,
    LearnerStats,
    Message,
    PolicyAnnounce,
    RunDone,
    SubtaskEvent,
)


def key_of(keys: Keys, msg: Message) -> str:
    """The key of ``keys``' run that ``msg`` is published on.

    :raises TypeError: ``msg`` is a query's request or reply, or not a published message.
    """
    if isinstance(msg, Frame):
        return keys.frame(msg.env)
    if isinstance(msg, Command):
        return keys.cmd(msg.env)
    if isinstance(msg, SubtaskEvent):
        return keys.subtask(msg.env)
    if isinstance(msg, PolicyAnnounce):
        return keys.policy_announce()
    if isinstance(msg, LearnerStats):
        return keys.stats()
    if isinstance(msg, EvalResult):
        return keys.eval_result(msg.subtask)
    if isinstance(msg, RunDone):
        return keys.eval_done()
    raise TypeError(f"{type(msg).__name__} is not published on a key of its own")
