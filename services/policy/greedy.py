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
from services.policy.observation import MAX_FRAME_STACK, DeviationBins, FrameStack, Observation
from services.policy.snapshot import SNAPSHOT_FORMAT, SnapshotError, read_weights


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
        :raises SnapshotError: on a malformed snapshot or one of another format, naming the
            field; the weights are checked in full (see
            :func:`services.policy.snapshot.read_weights`) before anything is built from them.
        """
        if not isinstance(metadata, Mapping):
            raise SnapshotError("metadata: expected a mapping")
        fmt = metadata.get("format")
        if type(fmt) is not int or fmt != SNAPSHOT_FORMAT:
            raise SnapshotError(
                f"metadata.format: snapshot format {fmt!r}, this trackshift reads only "
                f"{SNAPSHOT_FORMAT} (the snapshot was written by another build; rerun with --fresh)"
            )
        rng = np.random.default_rng(seed)
        if kind == "qtable":
            return cls(_QTablePolicy(metadata, weights, rng))
        if kind == "dqn":
            return cls(_NetworkPolicy(metadata, weights, rng))
        raise SnapshotError(f"kind: expected 'qtable' or 'dqn', got {kind!r}")

    def reset(self, obs: Observation) -> None:
        """Start an episode on its first frame."""
        self._impl.reset(obs)

    def act(self, obs: Observation) -> int:
        """The greedy action (0..8) for the current frame."""
        return self._impl.act(obs)


def _int_field(metadata: Mapping[str, Any], name: str, high: int | None = None) -> int:
    value = metadata.get(name)
    if type(value) is not int or value < 1 or (high is not None and value > high):
        bound = "a positive int" if high is None else f"an int in 1..{high}"
        raise SnapshotError(f"metadata.{name}: expected {bound}, got {value!r}")
    return value


class _QTablePolicy:
    def __init__(self, metadata: Mapping[str, Any], weights: bytes, rng: Any) -> None:
        n_bins = _int_field(metadata, "n_bins")
        # n_bins needs no bound of its own: a table larger than the blob is refused unread
        expected = {"q": (np.dtype(np.float64), (n_bins, N_ACTIONS))}
        self._rows = read_weights(weights, expected)["q"].tolist()
        self._bins = DeviationBins(n_bins)
        self._rng = rng

    def reset(self, obs: Observation) -> None:
        pass

    def act(self, obs: Observation) -> int:
        return greedy_action(self._rows[self._bins.encode(obs.deviation)], self._rng)


class _NetworkPolicy:
    def __init__(self, metadata: Mapping[str, Any], weights: bytes, rng: Any) -> None:
        import torch  # only deep snapshots pay for torch

        from services.policy.network import QNetwork

        # bounded before the network is built: its first layer grows with the frames
        frames = _int_field(metadata, "frame_stack", MAX_FRAME_STACK)
        self._torch = torch
        self._net = QNetwork(frames=frames)
        expected = {
            name: (np.dtype(np.float32), tuple(tensor.shape))
            for name, tensor in self._net.state_dict().items()
        }
        arrays = read_weights(weights, expected)
        self._net.load_state_dict({k: torch.from_numpy(v) for k, v in arrays.items()})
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
        if np.isnan(q).any():
            # Finite weights can still overflow to NaN, which compares false with everything and
            # leaves greedy_action no largest value: a NaN action is the worst one instead.
            q = np.where(np.isnan(q), -np.inf, q)
        return greedy_action(q, self._rng)
