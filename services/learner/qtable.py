"""The Q-table agent (docs/METHODS.md): 33 deviation bins x 9 actions, numpy and plain Python.

Watkins:  Q(s,a) <- (1 - a) Q(s,a) + a T Q(s,a)
Speedy (Azar et al. 2011):
    Q(s,a) <- Q(s,a) + a (T Q_prev(s,a) - Q(s,a)) + (1 - a)(T Q(s,a) - T Q_prev(s,a))
with T Q(s,a) = r + g max_b Q(s', b) for the observed transition, and Q_prev the table before the
previous update (kept as a second table). A terminal step (line lost) targets r alone; a truncated
one (end of an open track) bootstraps as usual. Q starts at 0.

The hot path is the Q-table's whole cost in a run targeted at thousands of steps a second, so the
tables live as lists of Python floats (scalar access on numpy arrays costs about a microsecond
each); they become numpy arrays in snapshots and checkpoints.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from protocol.actions import N_ACTIONS
from services.learner.epsilon import make_schedule
from services.learner.resume import check_resume
from services.learner.rng import generator_state, set_generator_state
from services.policy.greedy import greedy_action
from services.policy.observation import DeviationBins, Observation
from services.policy.snapshot import SNAPSHOT_FORMAT, PolicyData, pack_weights

if TYPE_CHECKING:  # annotations only: the config imports the registries
    from services.learner.config import LearnerConfig


class QTableAgent:
    """Tabular Q-learning on the binned deviation.

    :param config: a validated config with ``algorithm == "qtable"``.
    :param seed: seed of exploration and tie-breaking.
    """

    kind = "qtable"

    def __init__(self, config: LearnerConfig, seed: int) -> None:
        self.config = config
        self.bins = DeviationBins(config.n_bins)
        self.rng = np.random.default_rng(seed)
        self.schedule = make_schedule(config)
        n = config.n_bins
        self.q: list[list[float]] = [[0.0] * N_ACTIONS for _ in range(n)]
        self.q_prev: list[list[float]] = [[0.0] * N_ACTIONS for _ in range(n)]
        self.visits: list[list[int]] = [[0] * N_ACTIONS for _ in range(n)]
        self.state = 0
        self.steps = 0
        self._speedy = config.qtable_update == "speedy"
        self._azar = config.speedy_alpha == "azar"
        self._lr = config.lr
        self._gamma = config.gamma
        self._last = (-1, -1)  # entry of the previous update (speedy's Q_prev bookkeeping)
        self._env = 0  # the training env acted in (use_env); the others' states wait here
        self._env_states = [0]
        # (s, a, r, s', terminated) observed and not yet learned from
        self._pending: deque[tuple[int, int, float, int, bool]] = deque()
        self.max_pending = 1
        """Transitions :meth:`observe` may hold before :meth:`learn` (see the DQN agent's)."""

    @property
    def epsilon(self) -> float:
        return self.schedule.value

    @property
    def updates(self) -> int:
        """Updates made so far: one a step."""
        return self.steps

    def on_subtask_start(self, index: int) -> None:
        """Sub-task ``index`` (0-based) begins: epsilon <- 1/(index + 1)."""
        self.schedule.on_subtask_start(index)

    def on_subtask_end(self, index: int) -> None:
        """Sub-task ``index`` ended (nothing to do for a table)."""

    def on_subtask_revisit(self, index: int, earlier: int) -> None:
        """Sub-task ``index`` is a return to ``earlier`` (nothing to do for a table)."""

    def reset(self, obs: Observation) -> None:
        """An episode's first frame."""
        self.state = self.bins.encode(obs.deviation)

    def act(self) -> int:
        """Epsilon-greedy action on the current state, ties broken at random."""
        rng = self.rng
        if rng.random() < self.schedule.value:
            return int(rng.random() * N_ACTIONS)
        return greedy_action(self.q[self.state], rng)

    def greedy(self) -> int:
        """The greedy action on the current state (epsilon = 0), ties broken at random."""
        return greedy_action(self.q[self.state], self.rng)

    def use_env(self, index: int) -> None:
        """Reset, observe and act in training env ``index`` from now on (its own state)."""
        self._env_states[self._env] = self.state
        while len(self._env_states) <= index:
            self._env_states.append(0)
        self._env = index
        self.state = self._env_states[index]

    def act_batch(self, envs: Sequence[int]) -> list[int]:
        """Epsilon-greedy actions on the states of ``envs``, one after the other (a table lookup
        gains nothing from batching)."""
        actions = []
        for index in envs:
            self.use_env(index)
            actions.append(self.act())
        return actions

    def step(
        self, action: int, reward: float, obs: Observation, terminated: bool, truncated: bool
    ) -> dict[str, float]:
        """Learn from (state, action, reward, next state) and move to the next state:
        :meth:`observe` then :meth:`learn`.

        :returns: {"td_error": target - Q(s, a) before the update, "epsilon": after decay}.
        """
        self.observe(action, reward, obs, terminated, truncated)
        return self.learn()

    def observe(
        self, action: int, reward: float, obs: Observation, terminated: bool, truncated: bool
    ) -> None:
        """Move to the next state and keep the transition for :meth:`learn`, which must follow
        before the next observe; :meth:`act` in between acts on the new state with the table and
        epsilon from before the transition's update."""
        if len(self._pending) >= self.max_pending:
            raise RuntimeError("observe: the previous transition was not learned from")
        s2 = self.bins.encode(obs.deviation)
        self._pending.append((self.state, action, reward, s2, terminated))
        self.state = s2

    def learn(self) -> dict[str, float]:
        """The update of the transition :meth:`observe` kept, then epsilon decay.

        :returns: {"td_error": target - Q(s, a) before the update, "epsilon": after decay}.
        :raises RuntimeError: if no transition is waiting.
        """
        if not self._pending:
            raise RuntimeError("learn: no observed transition to learn from")
        s, a, reward, s2, terminated = self._pending.popleft()
        q = self.q
        q_sa = q[s][a]
        tq = reward if terminated else reward + self._gamma * max(q[s2])
        if self._speedy:
            q_prev = self.q_prev
            tq_prev = reward if terminated else reward + self._gamma * max(q_prev[s2])
            alpha = 1.0 / (self.visits[s][a] + 1) if self._azar else self._lr
            new = q_sa + alpha * (tq_prev - q_sa) + (1.0 - alpha) * (tq - tq_prev)
            # Q_prev <- Q_k before Q becomes Q_{k+1}. Q_k differs from Q_{k-1} only in the entry
            # the previous step updated, so copying that one entry is the whole copy.
            ls, la = self._last
            if ls >= 0:
                q_prev[ls][la] = q[ls][la]
            self._last = (s, a)
        else:
            new = q_sa + self._lr * (tq - q_sa)
        q[s][a] = new
        self.visits[s][a] += 1
        self.steps += 1
        self.schedule.step()
        return {"td_error": tq - q_sa, "epsilon": self.schedule.value}

    def q_array(self) -> np.ndarray:
        """The Q-table as a float64 (n_bins, 9) array."""
        return np.array(self.q, dtype=np.float64)

    def snapshot(self) -> PolicyData:
        """The current greedy policy: the Q-table and its state encoder."""
        metadata = {
            "format": SNAPSHOT_FORMAT,
            "algorithm": "qtable",
            "update": self.config.qtable_update,
            "n_bins": self.config.n_bins,
        }
        weights = pack_weights({"q": self.q_array()})
        return PolicyData(kind="qtable", metadata=metadata, weights=weights)

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume bit for bit.

        :raises RuntimeError: between :meth:`observe` and :meth:`learn` (a half-done step).
        """
        if self._pending:
            raise RuntimeError("state_dict: an observed transition is not learned from yet")
        return {
            "kind": self.kind,
            "config": self.config.to_dict(),
            "q": self.q_array(),
            "q_prev": np.array(self.q_prev, dtype=np.float64),
            "visits": np.array(self.visits, dtype=np.int64),
            "rng": generator_state(self.rng),
            "epsilon": self.schedule.value,
            "state": self.state,
            "steps": self.steps,
            "last_update": np.array(self._last, dtype=np.int64),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Resume from :meth:`state_dict`.

        :raises ValueError: if the checkpoint belongs to another kind or config.
        """
        check_resume(self.kind, self.config.to_dict(), state)
        shape = (self.config.n_bins, N_ACTIONS)
        for key in ("q", "q_prev", "visits"):
            if np.shape(state[key]) != shape:
                raise ValueError(f"{key}: expected shape {shape}, got {np.shape(state[key])}")
        self.q = np.asarray(state["q"], dtype=np.float64).tolist()
        self.q_prev = np.asarray(state["q_prev"], dtype=np.float64).tolist()
        self.visits = np.asarray(state["visits"], dtype=np.int64).tolist()
        set_generator_state(self.rng, state["rng"])
        self.schedule.value = float(state["epsilon"])
        self.state = int(state["state"])
        self.steps = int(state["steps"])
        ls, la = (int(x) for x in state["last_update"])
        self._last = (ls, la)
        self._pending.clear()
