import numpy as np
import pytest
import torch
from torch import nn

from services.common import statefile
from services.learner.agents import make_agent
from services.learner.config import LearnerConfig
from services.learner.dqn import DQNAgent
from services.learner.presets import get_preset
from services.learner.replay import Batch
from services.learner.strategies import STRATEGIES
from services.learner.strategies.ewc import OnlineEWC

from .helpers import drive, random_obs, random_transition


class TwoHeads(nn.Module):
    """A tiny network: the fake TD loss below reads ``used`` only."""

    def __init__(self) -> None:
        super().__init__()
        self.used = nn.Linear(2, 1)
        self.unused = nn.Linear(3, 1)


def features(batch: Batch) -> torch.Tensor:
    return batch.obs[:, 0, 0, :2]


def strategy_on(model: TwoHeads, **settings: float) -> OnlineEWC:
    config = get_preset("dqn-ewc", {"buffer_size": 20, "batch_size": 4, **settings})

    def td_loss(batch: Batch) -> torch.Tensor:
        loss: torch.Tensor = (model.used(features(batch)).squeeze(1) - batch.rewards) ** 2
        return loss

    strategy = STRATEGIES["ewc"](config, np.random.default_rng(0), td_loss)
    assert isinstance(strategy, OnlineEWC)
    return strategy


def test_penalty_is_half_lambda_times_fisher_weighted_squared_distance() -> None:
    model = TwoHeads()
    ewc = strategy_on(model, ewc_lambda=0.5)
    assert ewc.penalty(model, Batch.of(random_transition(np.random.default_rng(0)))) is None
    with torch.no_grad():
        model.used.weight.copy_(torch.tensor([[1.0, 2.0]]))
        model.used.bias.fill_(3.0)
        model.unused.weight.copy_(torch.tensor([[1.0, -1.0, 2.0]]))
        model.unused.bias.fill_(-2.0)
    # parameter order: used.weight (2), used.bias, unused.weight (3), unused.bias
    ewc.fisher = torch.tensor([1.0, 2.0, 3.0, 0.5, 0.0, 1.0, 4.0])
    ewc.anchor = torch.tensor([0.0, 1.0, 1.0, 1.0, 5.0, 2.0, 0.0])
    # squared distances 1, 1, 4, 0, 36, 0, 4; weighted 1 + 2 + 12 + 0 + 0 + 0 + 16 = 31
    penalty = ewc.penalty(model, Batch.of(random_transition(np.random.default_rng(0))))
    assert penalty is not None
    assert float(penalty.detach()) == pytest.approx(0.5 / 2 * 31)
    penalty.backward()  # type: ignore[no-untyped-call]  # d/dtheta = lambda F (theta - theta*)
    torch.testing.assert_close(model.used.weight.grad, torch.tensor([[0.5, 1.0]]))
    torch.testing.assert_close(model.unused.bias.grad, torch.tensor([-4.0]))


def test_fisher_is_the_mean_squared_gradient_and_zero_where_the_loss_does_not_reach() -> None:
    model = TwoHeads()
    ewc = strategy_on(model, ewc_samples=8, ewc_gamma=0.5)
    rng = np.random.default_rng(1)
    for _ in range(30):
        ewc.on_transition(random_transition(rng))
    sample = ewc.memory_sample(8)
    assert sample is not None and len(sample) == 8

    def expected() -> np.ndarray:
        x = features(sample).double().numpy()
        w = model.used.weight.detach().double().numpy()[0]
        b = float(model.used.bias.detach())
        residual = x @ w + b - sample.rewards.double().numpy()
        grads = np.concatenate([2 * residual[:, None] * x, 2 * residual[:, None]], axis=1)
        return np.concatenate([(grads**2).mean(axis=0), np.zeros(4)])

    first = expected()
    ewc.on_subtask_end(0, model)
    assert ewc.fisher is not None and ewc.anchor is not None
    np.testing.assert_allclose(ewc.fisher.numpy(), first, rtol=1e-5)
    assert (ewc.fisher >= 0).all() and (ewc.fisher[3:] == 0).all()
    assert all(p.grad is None for p in model.parameters())  # the model's .grad left alone
    anchor = torch.cat([p.detach().reshape(-1) for p in model.parameters()])
    assert torch.equal(ewc.anchor, anchor)
    with torch.no_grad():
        model.used.weight.add_(1.0)
    second = expected()
    ewc.on_subtask_end(1, model)  # online: F <- gamma F + F_new
    np.testing.assert_allclose(ewc.fisher.numpy(), 0.5 * first + second, rtol=1e-5)
    assert float(ewc.anchor[0]) == pytest.approx(float(anchor[0]) + 1.0)


def small(**overrides: float) -> LearnerConfig:
    base = {"buffer_size": 64, "batch_size": 4, "target_update_period": 10, "ewc_samples": 16}
    return get_preset("dqn-ewc", {**base, **overrides})


def run(config: LearnerConfig, seed: int, steps: int = 40) -> tuple[DQNAgent, list[int]]:
    agent = make_agent(config, seed=seed)
    assert isinstance(agent, DQNAgent)
    rng = np.random.default_rng(0)
    actions = []
    for task in range(3):
        agent.on_subtask_start(task)
        agent.reset(random_obs(rng))
        actions += drive(agent, rng, steps, start=task * steps)
        agent.on_subtask_end(task)
    return agent, actions


def ewc_of(agent: DQNAgent) -> OnlineEWC:
    assert isinstance(agent.strategy, OnlineEWC)
    return agent.strategy


def penalty_value(agent: DQNAgent, batch: Batch) -> float:
    penalty = agent.strategy.penalty(agent.online, batch)
    assert penalty is not None
    return float(penalty.detach())


def test_lambda_zero_is_plain_dqn_er_bit_for_bit() -> None:
    ewc, ewc_actions = run(small(ewc_lambda=0.0), seed=5)
    plain, plain_actions = run(small(ewc_lambda=0.0).replace(method="er"), seed=5)
    assert ewc_of(ewc).fisher is not None  # the estimate ran, and changed nothing
    assert ewc_actions == plain_actions
    for p, q in zip(ewc.online.parameters(), plain.online.parameters(), strict=True):
        assert torch.equal(p, q)
    penalised, _ = run(small(ewc_lambda=10.0), seed=5)
    assert any(
        not torch.equal(p, q)
        for p, q in zip(penalised.online.parameters(), plain.online.parameters(), strict=True)
    )


def test_dqn_ewc_run_round_trips_through_a_state_file_and_resumes_bit_for_bit() -> None:
    config = small()
    a, _ = run(config, seed=3, steps=100)
    a.on_subtask_start(3)
    probe = Batch.of(random_transition(np.random.default_rng(0)))
    assert penalty_value(a, probe) == 0  # anchored where it stands
    data = statefile.dumps("learner", a.state_dict())
    b = make_agent(config, seed=1234)
    assert isinstance(b, DQNAgent)
    b.load_state_dict(statefile.loads(data, "learner", "test"))
    for name in ("fisher", "anchor"):
        mine, theirs = getattr(ewc_of(a), name), getattr(ewc_of(b), name)
        assert mine is not None and theirs is not None and torch.equal(mine, theirs)
    rng_a, rng_b = np.random.default_rng(9), np.random.default_rng(9)
    acts_a = drive(a, rng_a, 50, start=300)
    acts_b = drive(b, rng_b, 50, start=300)
    assert penalty_value(a, probe) > 0  # the weights moved off the anchor: the penalty acts
    a.on_subtask_end(3)
    b.on_subtask_end(3)
    assert acts_a == acts_b
    for p, q in zip(a.online.parameters(), b.online.parameters(), strict=True):
        assert torch.equal(p, q)
    fa, fb = ewc_of(a).fisher, ewc_of(b).fisher
    assert fa is not None and fb is not None and torch.equal(fa, fb)
    assert a.epsilon == b.epsilon
