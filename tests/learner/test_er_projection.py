"""ER + A-GEM and ER + GEM: ER's replay update, projected against a separate episodic memory."""

import numpy as np
import pytest
import torch
from torch import nn

from services.common import statefile
from services.common.config_file import ConfigError
from services.learner.agents import make_agent
from services.learner.dqn import DQNAgent
from services.learner.presets import get_preset
from services.learner.replay import Batch, Transition
from services.learner.strategies import STRATEGIES
from services.learner.strategies.episodic import ProjectedReplay
from services.learner.strategies.grads import get_flat_grad

from .helpers import drive, random_obs, small_preset

METHODS = ["er-agem", "er-gem"]


def one_feature(reward: float) -> Transition:
    """A transition whose two features (the first two pixels) are 1."""
    s = np.zeros((3, 5, 100), dtype=np.uint8)
    s[0, 0, :2] = 255
    return Transition(s, 0, reward, s.copy(), False)


def strategy_on(model: nn.Linear, method: str) -> ProjectedReplay:
    """The method on a linear model; TD loss (w.x + b - r)^2, whole memory per reference."""
    config = get_preset(method, {"buffer_size": 8, "batch_size": 4, "memory_batch_size": 0})

    def td_loss(batch: Batch) -> torch.Tensor:
        loss: torch.Tensor = (model(batch.obs[:, 0, 0, :2]).squeeze(1) - batch.rewards) ** 2
        return loss

    strategy = STRATEGIES[method](config, np.random.default_rng(0), td_loss)
    assert isinstance(strategy, ProjectedReplay)
    return strategy


def replay_update(method: str, past_reward: float) -> tuple[torch.Tensor, torch.Tensor, int]:
    """One update of a strategy whose ER buffer holds the current sub-task's transitions (reward
    1) and whose memory holds an earlier sub-task's (``past_reward``), at zero weights.

    :returns: the replay gradient, the gradient after the hook, and the projection count.
    """
    model = nn.Linear(2, 1)
    nn.init.zeros_(model.weight)
    nn.init.zeros_(model.bias)
    strategy = strategy_on(model, method)
    strategy.on_subtask_start(0)
    for _ in range(5):
        strategy.episodic.add(one_feature(past_reward))
    strategy.on_subtask_start(1)
    for _ in range(5):
        strategy.on_transition(one_feature(1.0))
    batch = strategy.build_batch(Batch.of(one_feature(1.0)))
    strategy.td_loss(batch).mean().backward()  # type: ignore[no-untyped-call]
    before = get_flat_grad(model).clone()
    strategy.after_backward(model)
    return before, get_flat_grad(model), strategy.episodic.projections


@pytest.mark.parametrize("method", METHODS)
def test_projects_a_replay_gradient_that_conflicts_with_the_memory(method: str) -> None:
    # replay pulls the output up to 1, the memory down to -1: gradients -2(1,1,1) and +2(1,1,1)
    g, projected, count = replay_update(method, past_reward=-1.0)
    ref = -g
    assert float(g @ ref) < 0 and count == 1
    # the projected step no longer increases the memory's loss to first order
    assert float(projected @ ref) >= -1e-4 * float(ref @ ref)
    assert not torch.equal(projected, g)


@pytest.mark.parametrize("method", METHODS)
def test_leaves_a_replay_gradient_that_agrees_with_the_memory(method: str) -> None:
    g, after, count = replay_update(method, past_reward=1.0)
    assert count == 0 and torch.equal(after, g)


def run(preset: str, seed: int, tasks: int, steps: int = 30, **overrides: object) -> DQNAgent:
    agent = make_agent(small_preset(preset, **overrides), seed=seed)
    assert isinstance(agent, DQNAgent)
    rng = np.random.default_rng(0)
    for task in range(tasks):
        agent.on_subtask_start(task)
        agent.reset(random_obs(rng))
        drive(agent, rng, steps, start=task * steps)
        agent.on_subtask_end(task)
    return agent


def same_weights(a: DQNAgent, b: DQNAgent) -> bool:
    pairs = zip(a.online.parameters(), b.online.parameters(), strict=True)
    return all(torch.equal(p, q) for p, q in pairs)


def projected(agent: DQNAgent) -> ProjectedReplay:
    assert isinstance(agent.strategy, ProjectedReplay)
    return agent.strategy


@pytest.mark.parametrize("preset", METHODS)
def test_with_no_past_memory_the_run_is_dqn_er_bit_for_bit(preset: str) -> None:
    # within one sub-task the memory has no earlier partition, and filling it (below its size)
    # draws nothing from the agent's generator
    plain = run("dqn-er", seed=5, tasks=1, steps=25)
    er_cl = run(preset, seed=5, tasks=1, steps=25)
    assert len(projected(er_cl).episodic.memory.partitions[0]) == 25
    assert projected(er_cl).episodic.projections == 0
    assert same_weights(plain, er_cl)


@pytest.mark.parametrize("preset", METHODS)
def test_two_subtasks_repeat_bit_for_bit_and_project_in_the_second(preset: str) -> None:
    a, b = run(preset, seed=2, tasks=2), run(preset, seed=2, tasks=2)
    assert same_weights(a, b)
    assert projected(a).episodic.projections == projected(b).episodic.projections > 0
    assert not same_weights(a, run("dqn-er", seed=2, tasks=2))


@pytest.mark.parametrize("preset", METHODS)
def test_state_file_round_trip_resumes_bit_for_bit(preset: str) -> None:
    a = run(preset, seed=3, tasks=2, reference_period=3)
    a.on_subtask_start(2)
    drive(a, np.random.default_rng(1), 4, start=60)  # a checkpoint between two refreshes
    config = a.config
    b = make_agent(config, seed=1234)
    assert isinstance(b, DQNAgent)
    b.load_state_dict(statefile.loads(statefile.dumps("learner", a.state_dict()), "learner", "t"))
    state = projected(b).state_dict()
    assert set(state) == {"buffer", "memory", "projections", "refs", "ref_age"}
    assert sorted(projected(b).episodic.memory.partitions) == [0, 1, 2]
    rng_a, rng_b = np.random.default_rng(9), np.random.default_rng(9)
    assert drive(a, rng_a, 30, start=64) == drive(b, rng_b, 30, start=64)
    assert same_weights(a, b)
    assert projected(a).episodic.projections == projected(b).episodic.projections
    assert a.epsilon == b.epsilon


@pytest.mark.parametrize("preset", METHODS)
@pytest.mark.parametrize(
    ("size", "message"),
    [
        (2, r"3\.\.1000000 \(the memory is split over the sub-tasks seen\), got 2"),
        (0, r"3\.\.1000000"),
        (1_000_001, r"3\.\.1000000"),
        (1.5, "expected int"),
        (True, "expected int"),
    ],
)
def test_a_bad_episodic_size_is_refused_naming_it(preset: str, size: object, message: str):
    with pytest.raises(ConfigError, match=f"episodic_size: .*{message}"):
        get_preset(preset, {"episodic_size": size})


def test_episodic_size_is_a_setting_of_the_er_variants_only() -> None:
    assert get_preset("er-agem", {"episodic_size": 3}).method_settings == {"episodic_size": 3}
    for preset in ("dqn-er", "dqn-agem", "dqn-gem"):
        with pytest.raises(ConfigError, match=r"episodic_size.*a setting of method"):
            get_preset(preset, {"episodic_size": 100})


@pytest.mark.parametrize(
    ("preset", "overrides", "field"),
    [
        ("er-agem", {"buffer_size": 8}, "buffer_size"),  # ER's: a buffer of at least a batch
        ("er-agem", {"reference_period": 0}, "reference_period"),
        ("er-gem", {"memory_batch_size": -1}, "memory_batch_size"),
        ("er-gem", {"memory_strength": -0.5}, "memory_strength"),
    ],
)
def test_the_shared_fields_are_checked(preset: str, overrides: dict[str, object], field: str):
    with pytest.raises(ConfigError, match=field):
        get_preset(preset, overrides)


def test_presets_are_er_with_the_paper_memory() -> None:
    for preset in METHODS:
        config = get_preset(preset)
        fields = (config.buffer_size, config.batch_size, config.repeat_update, config.lr)
        assert fields == (10_000, 16, 1, 1e-2)
        assert config.method == preset and config.method_settings == {"episodic_size": 1_000}
    online, gem = get_preset("dqn-online"), get_preset("dqn-gem")
    assert online.method == "none"
    assert online.replace(method="gem") == gem  # dqn-gem's update without the memory
