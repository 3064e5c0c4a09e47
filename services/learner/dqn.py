"""The deep Q-learning agent: DQN and double DQN on 3 stacked grayscale frames (docs/METHODS.md).

Reads top to bottom, cleanrl style. Per environment step (``step`` = ``observe`` + ``learn``):
  1. observe: the new frame is pushed onto the frame stack: transition (s, a, r, s', terminal);
  2. observe: the strategy (none / ER / GEM / A-GEM / NSR+ / EWC / ER + GEM / ER + A-GEM) sees
     the transition;
  3. learn: ``repeat_update`` times: the strategy builds a batch, Huber loss of Q_online(s, a)
     against the target plus the strategy's penalty (if any), backward, the strategy may project
     the gradient, plain SGD step;
  4. learn: every ``target_update_period`` steps the online weights are copied into the target
     network;
  5. learn: epsilon decays.
Targets: plain  y = r + g (1 - terminal) max_a Q_target(s', a);
         double y = r + g (1 - terminal) Q_target(s', argmax_a Q_online(s', a)) (van Hasselt 2016).
A truncated step (end of an open track) bootstraps as usual; only a terminal one drops the
bootstrap. Everything random comes from one numpy generator seeded by ``seed`` (exploration,
tie-breaks, replay) and the initial weights from a torch generator seeded by ``seed``; torch runs
on ``torch_threads`` CPU threads, so a seeded run repeats bit for bit.
"""

from __future__ import annotations

import copy
import math
from collections import deque
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
import torch.nn.functional as F
from threadpoolctl import threadpool_limits
from torch import nn

from protocol.actions import N_ACTIONS
from services.learner.epsilon import make_schedule
from services.learner.errors import DivergenceError
from services.learner.replay import Batch, Transition, TransitionStore
from services.learner.resume import check_resume
from services.learner.rng import generator_state, set_generator_state
from services.learner.strategies import STRATEGIES
from services.learner.training_network import conv_backend, make_network
from services.policy.greedy import greedy_action
from services.policy.observation import FrameStack, Observation
from services.policy.snapshot import SNAPSHOT_FORMAT, PolicyData, pack_weights

if TYPE_CHECKING:  # annotations only: the config imports the registries
    from services.learner.config import LearnerConfig


def td_targets(
    batch: Batch,
    online: nn.Module,
    target: nn.Module,
    gamma: float,
    double: bool,
    q_next: torch.Tensor | None = None,
) -> torch.Tensor:
    """The TD targets y (B,) of a batch, without gradient.

    :param batch: the transitions.
    :param online: the online network (chooses the next action for double DQN).
    :param target: the target network (evaluates the next state).
    :param gamma: the discount.
    :param double: True for the double-DQN target, False for the plain max over the target net.
    :param q_next: the target network's Q-values of ``batch.next_obs`` (B, 9) if already known
        (cached); None computes them.
    """
    with torch.no_grad():
        if q_next is None:
            q_next = target(batch.next_obs)
        if double:
            best = online(batch.next_obs).argmax(dim=1, keepdim=True)
            v_next = q_next.gather(1, best).squeeze(1)
        else:
            v_next = q_next.max(dim=1).values
        return batch.rewards + gamma * (1.0 - batch.terminated) * v_next


class DQNAgent:
    """DQN / double DQN with a pluggable replay or continual-learning strategy.

    :param config: a validated config with ``algorithm`` "dqn" or "double".
    :param seed: seed of the initial weights, exploration, tie-breaks and replay.
    """

    kind = "dqn"
    cache_targets = True
    """Reuse the target network's values that stores cached per slot (see
    :meth:`TransitionStore.target_values`); False recomputes them for every batch (the reference
    computation the tests compare against)."""

    def __init__(self, config: LearnerConfig, seed: int) -> None:
        torch.set_num_threads(config.torch_threads)
        # numpy's BLAS as well (GEM's projection): left at a thread per core, two runs' spinning
        # pools on 2 cores made GEM about five times slower, and the thread count can change the
        # summation order of a result
        threadpool_limits(config.torch_threads, user_api="blas")
        self.config = config
        self.double = config.algorithm == "double"
        self.rng = np.random.default_rng(seed)
        self.online = make_network(seed, frames=config.frame_stack)
        self.target = copy.deepcopy(self.online)
        self.target.requires_grad_(False)
        self.params = [p for p in self.online.parameters() if p.requires_grad]
        self.schedule = make_schedule(config)
        self.frames = FrameStack(config.frame_stack)
        self._env_frames = [self.frames]  # one stack per training env (use_env)
        self.strategy = STRATEGIES[config.method](config, self.rng, self.td_loss)
        self.steps = 0  # environment steps learned from
        self.updates = 0  # gradient steps
        self.target_version = 0  # copies of the online net into the target net so far
        # the current transition lives in a one-slot store so that its target values are
        # computed once per step, not once per update
        self._current = TransitionStore(1, config.frame_stack)
        # transitions observed and not yet learned from, oldest first
        self._pending: deque[Transition] = deque()
        self.max_pending = 1
        """Transitions :meth:`observe` may hold before :meth:`learn`: 1, except for a learner
        that acts in N envs before learning from their steps (``act_first`` with N envs)."""

    # -- the TD loss, shared with the strategies ------------------------------------------------
    def target_q(self, batch: Batch) -> torch.Tensor:
        """The target network's Q-values (B, 9) of ``batch.next_obs``, from the stores' caches
        where the batch says where its rows came from."""
        sources = batch.sources
        if not self.cache_targets or sum(s.n for s in sources) != len(batch):
            with torch.inference_mode():
                q: torch.Tensor = self.target(batch.next_obs)
                return q
        pieces, row = [], 0
        for src in sources:
            rows = batch.next_obs[row : row + src.n]
            if src.store is None or src.idx is None:
                with torch.inference_mode():
                    pieces.append(self.target(rows))
            else:
                version = self.target_version
                pieces.append(src.store.target_values(src.idx, version, rows, self.target))
            row += src.n
        return pieces[0] if len(pieces) == 1 else torch.cat(pieces)

    def td_loss(self, batch: Batch) -> torch.Tensor:
        """Per-sample Huber losses (B,) of Q_online(s, a) against the (double) DQN target."""
        q_next = self.target_q(batch)
        y = td_targets(batch, self.online, self.target, self.config.gamma, self.double, q_next)
        q = self.online(batch.obs).gather(1, batch.actions.unsqueeze(1)).squeeze(1)
        return F.huber_loss(q, y, reduction="none", delta=self.config.huber_delta)

    # -- acting --------------------------------------------------------------------------------
    @property
    def epsilon(self) -> float:
        return self.schedule.value

    def q_values(self) -> np.ndarray:
        """Q_online of the current state, float32 (9,)."""
        with torch.inference_mode():
            x = torch.from_numpy(self.frames.tensor_array()).unsqueeze(0)
            q: np.ndarray = self.online(x)[0].numpy()
            return q

    def greedy(self) -> int:
        """The greedy action on the current state (epsilon = 0), ties broken at random."""
        return greedy_action(self.q_values(), self.rng)

    def act(self) -> int:
        """Epsilon-greedy action on the current state."""
        if self.rng.random() < self.schedule.value:
            return int(self.rng.integers(0, N_ACTIONS))
        return self.greedy()

    def use_env(self, index: int) -> None:
        """Reset, observe and act in training env ``index`` from now on: its own frame stack
        (a learner acting in several envs at once; env 0's is a single-env run's)."""
        self.frames = self._env_stack(index)

    def _env_stack(self, index: int) -> FrameStack:
        while len(self._env_frames) <= index:
            self._env_frames.append(FrameStack(self.config.frame_stack))
        return self._env_frames[index]

    def act_batch(self, envs: Sequence[int]) -> list[int]:
        """Epsilon-greedy actions on the states of ``envs`` (as :meth:`use_env` names them), the
        greedy ones from one forward pass (batched inference, as Ape-X actors): the exploration
        draws first, in the order of ``envs``, then the tie-breaks in that order."""
        eps = self.schedule.value
        actions: list[int | None] = [
            int(self.rng.integers(0, N_ACTIONS)) if self.rng.random() < eps else None for _ in envs
        ]
        greedy = [j for j, a in enumerate(actions) if a is None]
        if greedy:
            x = np.stack([self._env_stack(envs[j]).tensor_array() for j in greedy])
            with torch.inference_mode(), conv_backend(len(greedy)):
                q = self.online(torch.from_numpy(x)).numpy()
            for row, j in enumerate(greedy):
                actions[j] = greedy_action(q[row], self.rng)
        return [int(a) for a in actions if a is not None]

    # -- episode and sub-task events -----------------------------------------------------------
    def reset(self, obs: Observation) -> None:
        """An episode's first frame: the stack holds copies of it."""
        self.frames.reset(obs)

    def on_subtask_start(self, index: int) -> None:
        """Sub-task ``index`` (0-based) begins: epsilon <- 1/(index + 1); strategy hook."""
        self.schedule.on_subtask_start(index)
        self.strategy.on_subtask_start(index)

    def on_subtask_end(self, index: int) -> None:
        """Sub-task ``index`` ended: strategy hook, given the online network."""
        self.strategy.on_subtask_end(index, self.online)

    def on_subtask_revisit(self, index: int, earlier: int) -> None:
        """Sub-task ``index`` is a return to ``earlier``: strategy hook (epsilon unchanged)."""
        self.strategy.on_subtask_revisit(index, earlier)

    # -- learning ------------------------------------------------------------------------------
    def step(
        self, action: int, reward: float, obs: Observation, terminated: bool, truncated: bool
    ) -> dict[str, float]:
        """Learn from one environment step and move to its next state: :meth:`observe` then
        :meth:`learn`.

        :returns: {"loss": mean loss of the last update, "epsilon": after decay}.
        :raises DivergenceError: if a loss is NaN or infinite (no weights are changed by it).
        """
        self.observe(action, reward, obs, terminated, truncated)
        return self.learn()

    def observe(
        self, action: int, reward: float, obs: Observation, terminated: bool, truncated: bool
    ) -> None:
        """Move to the step's next state (frame stack) and keep its transition for learn;
        :meth:`learn` must follow before the next observe (before the ``max_pending``-th, which is
        1 but for N envs). :meth:`act` in between acts on the new state with the weights and
        epsilon from before the transition's updates."""
        if not 0 <= action < N_ACTIONS:
            raise ValueError(f"action: expected 0..{N_ACTIONS - 1}, got {action}")
        if len(self._pending) >= self.max_pending:
            raise RuntimeError("observe: the previous transition was not learned from")
        s = self.frames.frames.copy()
        self.frames.push(obs)
        t = Transition(s, int(action), float(reward), self.frames.frames.copy(), bool(terminated))
        self._pending.append(t)

    def learn(self) -> dict[str, float]:
        """The updates of the (oldest) transition :meth:`observe` stored, the target copy,
        epsilon decay.

        :returns: {"loss": mean loss of the last update, "epsilon": after decay}.
        :raises DivergenceError: if a loss is NaN or infinite (no weights are changed by it).
        :raises RuntimeError: if no transition is waiting.
        """
        if not self._pending:
            raise RuntimeError("learn: no observed transition to learn from")
        # The strategy gets the transition now, not at observe: with several observed (N envs)
        # each learn hands over its own one (NSR+ ranks it at its first update).
        t = self._pending.popleft()
        self.strategy.on_transition(t)
        self._current.put(0, t)
        current = self._current.gather(_SLOT_0)
        loss_value = 0.0
        for _ in range(self.config.repeat_update):
            batch = self.strategy.build_batch(current)
            with conv_backend(len(batch)):
                loss = self.td_loss(batch).mean()
                extra = self.strategy.penalty(self.online, batch)
                if extra is not None:
                    loss = loss + extra
                loss_value = float(loss.detach())
                if not math.isfinite(loss_value):
                    raise DivergenceError(
                        f"loss is {loss_value} at step {self.steps} (update {self.updates})"
                    )
                for p in self.params:
                    p.grad = None
                loss.backward()
            self.strategy.after_backward(self.online)
            self._sgd_step()
            self.updates += 1
        self.steps += 1
        if self.steps % self.config.target_update_period == 0:
            self.target.load_state_dict(self.online.state_dict())
            self.target_version += 1  # invalidates every cached target value
        self.schedule.step()
        return {"loss": loss_value, "epsilon": self.schedule.value}

    def _sgd_step(self) -> None:
        """Plain SGD, p <- p - lr grad. Written out: torch.optim.SGD's wrapper and hooks cost about
        0.15 ms a step, a tenth of a batch-16 update, and plain SGD has no state to keep."""
        lr = self.config.lr
        with torch.no_grad():
            for p in self.params:
                if p.grad is not None:
                    p.add_(p.grad, alpha=-lr)

    # -- snapshots and checkpoints -------------------------------------------------------------
    def snapshot(self) -> PolicyData:
        """The current greedy policy: the online network's weights (float32) and state encoder."""
        arrays = {k: v.detach().numpy() for k, v in self.online.state_dict().items()}
        metadata = {
            "format": SNAPSHOT_FORMAT,
            "algorithm": self.config.algorithm,
            "network": "cnn-8-16",
            "frame_stack": self.config.frame_stack,
        }
        return PolicyData(kind="dqn", metadata=metadata, weights=pack_weights(arrays))

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume bit for bit (plain SGD has no optimiser state beyond lr).

        :raises RuntimeError: between :meth:`observe` and :meth:`learn` (a half-done step).
        """
        if self._pending:
            raise RuntimeError("state_dict: an observed transition is not learned from yet")
        return {
            "kind": self.kind,
            "config": self.config.to_dict(),
            "online": _arrays(self.online),
            "target": _arrays(self.target),
            "strategy": self.strategy.state_dict(),
            "rng": generator_state(self.rng),
            "epsilon": self.schedule.value,
            "frames": self.frames.frames.copy(),
            "steps": self.steps,
            "updates": self.updates,
            "target_version": self.target_version,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Resume from :meth:`state_dict`.

        :raises ValueError: if the checkpoint belongs to another kind or config.
        """
        check_resume(self.kind, self.config.to_dict(), state)
        _load_arrays(self.online, state["online"], "online")
        _load_arrays(self.target, state["target"], "target")
        self.strategy.load_state_dict(state["strategy"])
        set_generator_state(self.rng, state["rng"])
        self.schedule.value = float(state["epsilon"])
        frames = np.asarray(state["frames"], dtype=np.uint8)
        if frames.shape != self.frames.frames.shape:
            raise ValueError(f"frames: expected shape {self.frames.frames.shape}")
        self.frames.frames[:] = frames
        self.steps = int(state["steps"])
        self.updates = int(state["updates"])
        self.target_version = int(state["target_version"])
        self._current = TransitionStore(1, self.config.frame_stack)
        self._pending.clear()


_SLOT_0 = np.zeros(1, dtype=np.int64)


def _arrays(net: nn.Module) -> dict[str, np.ndarray]:
    return {k: v.detach().numpy().copy() for k, v in net.state_dict().items()}


def _load_arrays(net: nn.Module, arrays: dict[str, np.ndarray], where: str) -> None:
    expected = net.state_dict()
    if set(arrays) != set(expected):
        raise ValueError(f"{where}: expected tensors {sorted(expected)}, got {sorted(arrays)}")
    with torch.no_grad():
        for name, tensor in expected.items():
            value = np.asarray(arrays[name])
            if value.shape != tuple(tensor.shape):
                raise ValueError(f"{where}.{name}: expected shape {tuple(tensor.shape)}")
            tensor.copy_(torch.from_numpy(value.astype(np.float32)))
