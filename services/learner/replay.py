"""Transitions, mini-batches and the memories the replay strategies share.

Memories are preallocated numpy arrays (states as uint8 frame stacks, exactly what the agent saw),
and a mini-batch is gathered by fancy indexing and converted to float32 in one go: no Python loop
over batch items on the hot path.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import torch

from protocol.actions import N_ACTIONS
from protocol.messages import IMAGE_SHAPE

FLOAT_MIRROR_MAX = 4096
"""Stores of at most this many slots also keep float32 copies of their states (12 MB for 1,000
transitions of 3 frames): a CL memory is gathered or scored several times a step, and converting
uint8 -> float32 each time cost more than the copy (NSR+ scores all 1,000 states every step)."""


class Transition(NamedTuple):
    """One environment step as memories store it.

    :param obs: uint8 (k, 5, 100) frame stack before the action.
    :param action: action index 0..8.
    :param reward: the reward of the step.
    :param next_obs: uint8 (k, 5, 100) frame stack after the action.
    :param terminated: True when the line was lost (the target is the reward alone).
    """

    obs: np.ndarray
    action: int
    reward: float
    next_obs: np.ndarray
    terminated: bool


class Source(NamedTuple):
    """Rows of a batch that came from a store: ``n`` rows, from ``store``'s slots ``idx``.

    :param store: the store, or None for rows of unknown origin.
    :param idx: the slots (None with ``store`` None).
    :param n: number of rows.
    """

    store: TransitionStore | None
    idx: np.ndarray | None
    n: int


@dataclass
class Batch:
    """A mini-batch as torch tensors: states float32 (B, k, 5, 100) in [0, 1]."""

    obs: torch.Tensor
    actions: torch.Tensor  # int64 (B,)
    rewards: torch.Tensor  # float32 (B,)
    next_obs: torch.Tensor
    terminated: torch.Tensor  # float32 (B,), 1.0 for a terminal step
    sources: tuple[Source, ...] = ()
    """Where the rows came from, in order (empty: unknown), so that the agent can reuse the target
    network's values a store cached for its slots (:meth:`TransitionStore.target_values`)."""

    def __len__(self) -> int:
        return int(self.actions.shape[0])

    @staticmethod
    def of(t: Transition) -> Batch:
        """A batch of the single transition ``t``."""
        return Batch(
            obs=_to_float(t.obs[None]),
            actions=torch.tensor([t.action], dtype=torch.int64),
            rewards=torch.tensor([t.reward], dtype=torch.float32),
            next_obs=_to_float(t.next_obs[None]),
            terminated=torch.tensor([1.0 if t.terminated else 0.0], dtype=torch.float32),
        )

    @staticmethod
    def cat(first: Batch, second: Batch) -> Batch:
        """The two batches one after the other."""
        sources = first.sources + second.sources if first.sources and second.sources else ()
        obs, actions, rewards, next_obs, terminated = (
            torch.cat([a, b]) for a, b in zip(_fields(first), _fields(second), strict=True)
        )
        return Batch(obs, actions, rewards, next_obs, terminated, sources)


def _fields(b: Batch) -> tuple[torch.Tensor, ...]:
    return (b.obs, b.actions, b.rewards, b.next_obs, b.terminated)


def _to_float(frames: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(frames).to(torch.float32).div_(255.0)


_ARRAYS = ("obs", "next_obs", "actions", "rewards", "terminated", "q_next", "q_version")


class TransitionStore:
    """Preallocated arrays holding up to ``capacity`` transitions in slots 0 .. size - 1.

    Besides the transitions a store caches, per slot, the target network's Q-values of the next
    state (``q_next``) and the target version they were computed under (``q_version``, -1 =
    none): the target network changes only every ``target_update_period`` steps while a memory
    sample is drawn many times in between, so its target forward pass is paid once per target
    copy instead of once per draw. Writing a slot invalidates its entry.

    :param capacity: number of slots.
    :param frames: frames per stacked state.
    """

    def __init__(self, capacity: int, frames: int) -> None:
        shape = (capacity, frames, IMAGE_SHAPE[0], IMAGE_SHAPE[1])
        self.capacity = capacity
        self.frames = frames
        self.obs = np.zeros(shape, dtype=np.uint8)
        self.next_obs = np.zeros(shape, dtype=np.uint8)
        self.actions = np.zeros(capacity, dtype=np.int64)
        self.rewards = np.zeros(capacity, dtype=np.float32)
        self.terminated = np.zeros(capacity, dtype=np.float32)
        self.q_next = np.zeros((capacity, N_ACTIONS), dtype=np.float32)
        self.q_version = np.full(capacity, -1, dtype=np.int64)
        self.size = 0
        self._mirror()

    def _mirror(self) -> None:
        """(Re)build the float32 copies of the states (small stores only)."""
        self.obs_f: np.ndarray | None = None
        self.next_obs_f: np.ndarray | None = None
        if self.capacity <= FLOAT_MIRROR_MAX:
            self.obs_f = _to_float(self.obs).numpy()
            self.next_obs_f = _to_float(self.next_obs).numpy()

    def put(self, slot: int, t: Transition) -> None:
        """Write ``t`` into ``slot`` (slot <= size; writing at ``size`` grows the store)."""
        self.obs[slot] = t.obs
        self.next_obs[slot] = t.next_obs
        self.actions[slot] = t.action
        self.rewards[slot] = t.reward
        self.terminated[slot] = 1.0 if t.terminated else 0.0
        self.q_version[slot] = -1
        if self.obs_f is not None and self.next_obs_f is not None:
            # the same conversion as _to_float on a batch, so the values are identical
            self.obs_f[slot] = _to_float(self.obs[slot]).numpy()
            self.next_obs_f[slot] = _to_float(self.next_obs[slot]).numpy()
        if slot == self.size:
            self.size += 1

    def gather(self, idx: np.ndarray) -> Batch:
        """The transitions in slots ``idx`` as a batch."""
        if self.obs_f is not None and self.next_obs_f is not None:
            obs, next_obs = (
                torch.from_numpy(self.obs_f[idx]),
                torch.from_numpy(self.next_obs_f[idx]),
            )
        else:
            obs, next_obs = _to_float(self.obs[idx]), _to_float(self.next_obs[idx])
        return Batch(
            obs=obs,
            actions=torch.from_numpy(self.actions[idx]),
            rewards=torch.from_numpy(self.rewards[idx]),
            next_obs=next_obs,
            terminated=torch.from_numpy(self.terminated[idx]),
            sources=(Source(self, np.asarray(idx), len(idx)),),
        )

    def all(self) -> Batch:
        """Every stored transition as one batch."""
        return self.gather(np.arange(self.size))

    def view(self) -> Batch:
        """Every stored transition as one batch that shares the store's memory where it can (no
        copy of the float states): valid only until the store is next written, for read-only use
        such as scoring."""
        if self.obs_f is None or self.next_obs_f is None:
            return self.all()
        n = self.size
        return Batch(
            obs=torch.from_numpy(self.obs_f[:n]),
            actions=torch.from_numpy(self.actions[:n]),
            rewards=torch.from_numpy(self.rewards[:n]),
            next_obs=torch.from_numpy(self.next_obs_f[:n]),
            terminated=torch.from_numpy(self.terminated[:n]),
            sources=(Source(self, np.arange(n), n),),
        )

    def target_values(
        self,
        idx: np.ndarray,
        version: int,
        next_obs: torch.Tensor,
        target: Callable[[torch.Tensor], torch.Tensor],
    ) -> torch.Tensor:
        """The target network's Q-values (len(idx), 9) of the next states in slots ``idx``.

        Slots whose cache entry is not of ``version`` are computed by one call of ``target`` on
        their rows of ``next_obs`` (each distinct slot once) and cached.

        :param idx: the slots, as the batch's rows.
        :param version: the current target network's version (the agent's count of copies).
        :param next_obs: the batch's next states, row i = slot idx[i].
        :param target: the target network (called without gradient).
        """
        stale = self.q_version[idx] != version
        if stale.any():
            slots, first = np.unique(idx[stale], return_index=True)
            rows = torch.from_numpy(np.flatnonzero(stale)[first])
            with torch.inference_mode():
                self.q_next[slots] = target(next_obs.index_select(0, rows)).numpy()
            self.q_version[slots] = version
        return torch.from_numpy(self.q_next[idx])

    def keep(self, idx: np.ndarray) -> None:
        """Keep only slots ``idx`` (in that order) and shrink the capacity to their number."""
        m = len(idx)
        for name in _ARRAYS:
            setattr(self, name, getattr(self, name)[idx].copy())
        self.capacity = m
        self.size = m
        self._mirror()

    def state_dict(self) -> dict[str, Any]:
        n = self.size
        state: dict[str, Any] = {"capacity": self.capacity, "size": n}
        for name in _ARRAYS:
            state[name] = getattr(self, name)[:n].copy()
        return state

    @classmethod
    def from_state_dict(cls, state: dict[str, Any], frames: int) -> TransitionStore:
        store = cls(int(state["capacity"]), frames)
        n = int(state["size"])
        if n > store.capacity:
            raise ValueError(f"memory.size: {n} exceeds capacity {store.capacity}")
        for name in _ARRAYS:
            arr = np.asarray(state[name])
            target = getattr(store, name)
            if arr.shape != (n, *target.shape[1:]):
                raise ValueError(f"memory.{name}: expected shape {(n, *target.shape[1:])}")
            target[:n] = arr
        store.size = n
        store._mirror()
        return store


class ReservoirBuffer:
    """Reservoir sampling (Vitter's algorithm R): after n items every one is kept with probability
    min(1, capacity / n).

    :param capacity: number of transitions kept.
    :param frames: frames per stacked state.
    :param rng: the generator of slot choices and samples.
    """

    def __init__(self, capacity: int, frames: int, rng: np.random.Generator) -> None:
        self.store = TransitionStore(capacity, frames)
        self.rng = rng
        self.seen = 0

    def __len__(self) -> int:
        return self.store.size

    def add(self, t: Transition) -> int:
        """Offer ``t``; returns the slot it went into, or -1 if it was not kept."""
        store = self.store
        self.seen += 1
        if store.size < store.capacity:
            slot = store.size
        else:
            j = int(self.rng.integers(0, self.seen))
            if j >= store.capacity:
                return -1
            slot = j
        store.put(slot, t)
        return slot

    def sample(self, n: int) -> Batch:
        """``n`` transitions drawn uniformly with replacement (the buffer must not be empty)."""
        return self.store.gather(self.rng.integers(0, self.store.size, n))

    def shrink(self, capacity: int) -> None:
        """Keep a uniform random subset of ``capacity`` transitions (no-op if already smaller)."""
        store = self.store
        if capacity >= store.capacity:
            return
        if store.size > capacity:
            store.keep(np.sort(self.rng.choice(store.size, capacity, replace=False)))
        else:
            # under-full: nothing to drop; the arrays (old capacity long) keep room to refill
            store.capacity = capacity

    def state_dict(self) -> dict[str, Any]:
        return {"seen": self.seen, "store": self.store.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.store = TransitionStore.from_state_dict(state["store"], self.store.frames)
        self.seen = int(state["seen"])


class PartitionedMemory:
    """GEM/A-GEM's episodic memory: M transitions split evenly over the sub-tasks seen (M/t each).

    Each sub-task fills its own partition by reservoir sampling; when a new sub-task opens, every
    older partition keeps a uniform random subset of M/t.

    :param total: M, the whole memory.
    :param frames: frames per stacked state.
    :param rng: the generator of slot choices, shrinking and samples.
    """

    def __init__(self, total: int, frames: int, rng: np.random.Generator) -> None:
        self.total = total
        self.frames = frames
        self.rng = rng
        self.partitions: dict[int, ReservoirBuffer] = {}
        self.current = -1

    def open(self, index: int) -> None:
        """Sub-task ``index`` begins: give it a partition (idempotent for a known index)."""
        if index not in self.partitions:
            share = max(1, self.total // (len(self.partitions) + 1))
            for part in self.partitions.values():
                part.shrink(share)
            self.partitions[index] = ReservoirBuffer(share, self.frames, self.rng)
        self.current = index

    def merge(self, index: int, earlier: int) -> None:
        """Sub-task ``index`` is a return to ``earlier``: ``index``'s transitions are offered to
        ``earlier``'s partition (reservoir sampling, as if they had come to it), ``index``'s
        partition is dropped and ``earlier``'s becomes the current one. The shares are not
        grown back: until the next new sub-task the memory holds one share less than M.

        :raises ValueError: either index has no partition, or they are the same.
        """
        if index == earlier or index not in self.partitions or earlier not in self.partitions:
            known = sorted(self.partitions)
            raise ValueError(f"merge: partitions {index} into {earlier}; known {known}")
        src, dst = self.partitions.pop(index), self.partitions[earlier]
        store = src.store
        for i in range(store.size):
            dst.add(Transition(store.obs[i], int(store.actions[i]), float(store.rewards[i]),
                               store.next_obs[i], bool(store.terminated[i] > 0.5)))  # fmt: skip
        self.current = earlier

    def add(self, t: Transition) -> None:
        """Offer ``t`` to the current sub-task's partition (opening sub-task 0 if none is open)."""
        if self.current < 0:
            self.open(0)
        self.partitions[self.current].add(t)

    def past(self) -> list[ReservoirBuffer]:
        """Non-empty partitions of earlier sub-tasks, in sub-task order."""
        return [p for i, p in sorted(self.partitions.items()) if i != self.current and len(p)]

    def sample_partition(self, part: ReservoirBuffer, n: int) -> Batch:
        """``n`` distinct transitions of ``part`` (all of it when ``n`` is 0 or >= its size)."""
        size = len(part)
        if n <= 0 or n >= size:
            return part.store.all()
        return part.store.gather(np.sort(self.rng.choice(size, n, replace=False)))

    def sample_past(self, n: int) -> Batch | None:
        """``n`` distinct transitions drawn uniformly from all earlier sub-tasks' partitions pooled
        (all of them when ``n`` is 0 or exceeds their number); None if there are none."""
        past = self.past()
        sizes = np.array([len(p) for p in past], dtype=np.int64)
        total = int(sizes.sum())
        if total == 0:
            return None
        if n <= 0 or n >= total:
            picks = np.arange(total)
        else:
            picks = np.sort(self.rng.choice(total, n, replace=False))
        starts = np.concatenate([[0], np.cumsum(sizes)])
        batch: Batch | None = None
        for k, part in enumerate(past):
            local = picks[(picks >= starts[k]) & (picks < starts[k + 1])] - starts[k]
            if len(local):
                piece = part.store.gather(local)
                batch = piece if batch is None else Batch.cat(batch, piece)
        return batch

    def state_dict(self) -> dict[str, Any]:
        return {
            "current": self.current,
            "indices": np.array(sorted(self.partitions), dtype=np.int64),
            "partitions": {str(i): p.state_dict() for i, p in self.partitions.items()},
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.partitions = {}
        for i in np.asarray(state["indices"]).tolist():
            part = ReservoirBuffer(1, self.frames, self.rng)
            part.load_state_dict(state["partitions"][str(i)])
            self.partitions[int(i)] = part
        self.current = int(state["current"])
