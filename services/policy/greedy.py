"""A frozen policy rebuilt from a snapshot, acting with epsilon = 0 and no learning.

torch is imported only when a deep snapshot is rebuilt, so a Q-table evaluator does not pay for it.

Greedy choice breaks ties at random with a seeded generator, in training and in evaluation: a
first-index tie-break picks action 0 (no movement) on a state whose Q-values are all still 0 and
freezes the robot (docs/METHODS.md, "Agents").
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol

import numpy as np

from protocol.actions import N_ACTIONS
from services.policy.observation import DeviationBins, FrameStack, Observation
from services.policy.snapshot import SNAPSHOT_FORMAT, SnapshotError, unpack_arrays


def greedy_action(q: np.ndarray | list[float], rng: np.random.Generator) -> int:
    """Index of the largest Q-value, ties broken uniformly at random with ``rng``.

    :param q: the Q-values of one state.
    :param rng: the generator that breaks ties (one draw only when there is a tie).
    """
    values = q.tolist() if isinstance(q, np.ndarray) else q
    best = max(values)
    ties = [i for i, v in enumerate(values) if v == best]
    if len(ties) == 1:
        return ties[0]
    return ties[int(rng.random() * len(ties))]


class _Policy(Protocol):
    def reset(self, obs: Observation) -> None: ...
    def act(self, obs: Observation) -> int: ...


class GreedyPolicy:
    """A frozen policy acting with epsilon = 0 and no learning.

    Build it with :meth:`from_snapshot`; call :meth:`reset` on an episode's first frame and
    :meth:`act` on every frame (including the first one: ``act`` pushes the frame for stacked states
    unless it is the one just given to ``reset``).
    """

    def __init__(self, impl: _Policy) -> None:
        self._impl = impl

    @classmethod
    def from_snapshot(
        cls, kind: str, metadata: Mapping[str, Any], weights: bytes, seed: int
    ) -> GreedyPolicy:
        """Rebuild a frozen policy from a snapshot's parts.

        :param kind: "qtable" or "dqn".
        :param metadata: the snapshot's metadata.
        :param weights: the snapshot's weight bytes.
        :param seed: seed of the tie-breaking generator.
        :raises SnapshotError: on a malformed snapshot, naming the field.
        """
        if not isinstance(metadata, Mapping):
            raise SnapshotError("metadata: expected a mapping")
        fmt = metadata.get("format")
        if fmt != SNAPSHOT_FORMAT:
            raise SnapshotError(f"metadata.format: expected {SNAPSHOT_FORMAT}, got {fmt!r}")
        arrays = unpack_arrays(metadata.get("arrays"), weights)
        rng = np.random.default_rng(seed)
        if kind == "qtable":
            return cls(_QTablePolicy(metadata, arrays, rng))
        if kind == "dqn":
            return cls(_NetworkPolicy(metadata, arrays, rng))
        raise SnapshotError(f"kind: expected 'qtable' or 'dqn', got {kind!r}")

    def reset(self, obs: Observation) -> None:
        """Start an episode on its first frame."""
        self._impl.reset(obs)

    def act(self, obs: Observation) -> int:
        """The greedy action (0..8) for the current frame."""
        return self._impl.act(obs)


def _int_field(metadata: Mapping[str, Any], name: str) -> int:
    value = metadata.get(name)
    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        raise SnapshotError(f"metadata.{name}: expected a positive int, got {value!r}")
    return value


class _QTablePolicy:
    def __init__(
        self, metadata: Mapping[str, Any], arrays: dict[str, np.ndarray], rng: Any
    ) -> None:
        n_bins = _int_field(metadata, "n_bins")
        q = arrays.get("q")
        if q is None or q.shape != (n_bins, N_ACTIONS):
            raise SnapshotError(f"arrays.q: expected shape {(n_bins, N_ACTIONS)}")
        self._rows = q.tolist()
        self._bins = DeviationBins(n_bins)
        self._rng = rng

    def reset(self, obs: Observation) -> None:
        pass

    def act(self, obs: Observation) -> int:
        return greedy_action(self._rows[self._bins.encode(obs.deviation)], self._rng)


class _NetworkPolicy:
    def __init__(
        self, metadata: Mapping[str, Any], arrays: dict[str, np.ndarray], rng: Any
    ) -> None:
        import torch  # only deep snapshots pay for torch

        from services.policy.network import QNetwork

        frames = _int_field(metadata, "frame_stack")
        self._torch = torch
        self._net = QNetwork(frames=frames)
        expected = self._net.state_dict()
        if set(arrays) != set(expected):
            raise SnapshotError(f"arrays: expected names {sorted(expected)}, got {sorted(arrays)}")
        for name, tensor in expected.items():
            if tuple(arrays[name].shape) != tuple(tensor.shape):
                raise SnapshotError(f"arrays.{name}: expected shape {tuple(tensor.shape)}")
        self._net.load_state_dict(
            {k: torch.from_numpy(v.astype(np.float32)) for k, v in arrays.items()}
        )
        self._net.eval()
        self._stack = FrameStack(frames)
        self._rng = rng
        self._fresh = False

    def reset(self, obs: Observation) -> None:
        self._stack.reset(obs)
        self._fresh = True

    def act(self, obs: Observation) -> int:
        if not self._fresh:
            self._stack.push(obs)
        self._fresh = False
        with self._torch.inference_mode():
            x = self._torch.from_numpy(self._stack.tensor_array()).unsqueeze(0)
            q = self._net(x)[0].numpy()
        return greedy_action(q, self._rng)
