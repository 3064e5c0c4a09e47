import math

import numpy as np
import pytest
import torch
from torch import nn

from services.learner.agents import make_agent
from services.learner.dqn import DivergenceError, td_targets
from services.learner.replay import Batch
from services.policy.greedy import GreedyPolicy
from services.policy.snapshot import SNAPSHOT_FORMAT, SnapshotError, read_weights

from .helpers import drive, random_obs
from .helpers import small_preset as small


class Fixed(nn.Module):
    def __init__(self, values):
        super().__init__()
        self.values = torch.tensor(values, dtype=torch.float32)

    def forward(self, x):
        return self.values.expand(x.shape[0], -1)


def one_batch(reward=0.5, terminated=0.0):
    z = torch.zeros(1, 3, 5, 100)
    return Batch(z, torch.tensor([0]), torch.tensor([reward]), z, torch.tensor([terminated]))


def test_double_and_plain_targets_differ_as_they_must():
    online = Fixed([0.0, 3.0, 1.0, 0, 0, 0, 0, 0, 0])  # online prefers action 1
    target = Fixed([0.0, 0.2, 5.0, 0, 0, 0, 0, 0, 0])  # target's max is action 2
    batch = one_batch(reward=0.5)
    plain = td_targets(batch, online, target, gamma=0.75, double=False)
    double = td_targets(batch, online, target, gamma=0.75, double=True)
    assert float(plain) == pytest.approx(0.5 + 0.75 * 5.0)
    assert float(double) == pytest.approx(0.5 + 0.75 * 0.2)
    terminal = one_batch(reward=-1.0, terminated=1.0)
    assert float(td_targets(terminal, online, target, 0.75, True)) == pytest.approx(-1.0)
    assert float(td_targets(terminal, online, target, 0.75, False)) == pytest.approx(-1.0)


def weights(agent):
    return [p.detach().clone() for p in agent.online.parameters()]


@pytest.mark.parametrize(
    "preset",
    [
        "dqn-er", "ddqn-er", "dqn-gem", "dqn-agem", "dqn-nsr", "dqn-ewc", "dqn-online", "er-agem",
        "er-gem",
    ],
)  # fmt: skip
def test_determinism_same_seed_identical_other_seed_differs(preset):
    runs = []
    for seed in (7, 7, 8):
        agent = make_agent(small(preset), seed=seed)
        rng = np.random.default_rng(0)  # same observations for every run
        agent.on_subtask_start(0)
        agent.reset(random_obs(rng))
        drive(agent, rng, 25)
        agent.on_subtask_end(0)
        agent.on_subtask_start(1)
        drive(agent, rng, 25, start=25)
        runs.append(weights(agent))
    for a, b in zip(runs[0], runs[1], strict=True):
        assert torch.equal(a, b)
    assert any(not torch.equal(a, c) for a, c in zip(runs[0], runs[2], strict=True))


def test_learning_changes_weights_and_target_follows():
    agent = make_agent(small("dqn-er", target_update_period=5), seed=1)
    before = weights(agent)
    rng = np.random.default_rng(0)
    agent.reset(random_obs(rng))
    drive(agent, rng, 5)
    after = weights(agent)
    assert any(not torch.equal(a, b) for a, b in zip(before, after, strict=True))
    for p, q in zip(agent.online.parameters(), agent.target.parameters(), strict=True):
        assert torch.equal(p, q)  # copied at step 5


def _trained_dqn_er():
    """A dqn-er agent after 30 steps, the generator that drove it, and its snapshot."""
    agent = make_agent(small("dqn-er"), seed=2)
    rng = np.random.default_rng(1)
    agent.reset(random_obs(rng))
    drive(agent, rng, 30)
    return agent, rng, agent.snapshot()


def test_snapshot_policy_acts_like_agent_greedy():
    agent, rng, snap = _trained_dqn_er()
    policy = GreedyPolicy.from_snapshot(snap.kind, snap.metadata, snap.weights, seed=0)
    first = random_obs(rng)
    agent.reset(first)
    policy.reset(first)
    for i in range(40):
        o = first if i == 0 else random_obs(rng)
        if i:
            agent.frames.push(o)
        q = agent.q_values()
        assert policy.act(o) == int(np.argmax(q))


def test_snapshot_weights_are_the_online_network_bit_for_bit():
    agent, _, snap = _trained_dqn_er()
    online = {k: v.detach().numpy() for k, v in agent.online.state_dict().items()}
    expected = {k: (v.dtype, v.shape) for k, v in online.items()}
    back = read_weights(snap.weights, expected)
    assert all(back[k].tobytes() == v.tobytes() for k, v in online.items())
    assert "arrays" not in snap.metadata and snap.metadata["format"] == SNAPSHOT_FORMAT


def test_snapshot_rejects_malformed():
    snap = make_agent(small("dqn-er"), seed=2).snapshot()
    with pytest.raises(SnapshotError, match="weights"):
        GreedyPolicy.from_snapshot("dqn", snap.metadata, snap.weights[:-4], seed=0)
    with pytest.raises(SnapshotError, match="kind"):
        GreedyPolicy.from_snapshot("ppo", snap.metadata, snap.weights, seed=0)
    bad = dict(snap.metadata, format=99)
    with pytest.raises(SnapshotError, match="format"):
        GreedyPolicy.from_snapshot("dqn", bad, snap.weights, seed=0)


@pytest.mark.parametrize(
    ("preset", "overrides"),
    [
        ("ddqn-er", {}),
        ("dqn-gem", {}),
        ("dqn-agem", {}),
        ("dqn-nsr", {}),
        ("dqn-ewc", {"ewc_samples": 8}),
        # a checkpoint between two refreshes must carry the cached reference gradients
        ("dqn-gem", {"reference_period": 4}),
        ("dqn-agem", {"reference_period": 2}),
        ("dqn-online", {}),
        ("er-agem", {}),
        ("er-gem", {}),
        ("er-agem", {"reference_period": 2}),
        ("er-gem", {"reference_period": 4}),
    ],
)
def test_state_dict_round_trip_resumes_identically(preset, overrides):
    config = small(preset, **overrides)
    a = make_agent(config, seed=3)
    rng = np.random.default_rng(4)
    a.on_subtask_start(0)
    a.reset(random_obs(rng))
    drive(a, rng, 20)
    a.on_subtask_start(1)
    drive(a, rng, 5, start=20)
    b = make_agent(config, seed=1234)
    b.load_state_dict(a.state_dict())
    rng_a, rng_b = np.random.default_rng(9), np.random.default_rng(9)
    acts_a = drive(a, rng_a, 15, start=25)
    acts_b = drive(b, rng_b, 15, start=25)
    assert acts_a == acts_b
    for p, q in zip(a.online.parameters(), b.online.parameters(), strict=True):
        assert torch.equal(p, q)
    assert a.epsilon == b.epsilon


def test_nan_loss_raises_divergence_error_and_keeps_weights():
    agent = make_agent(small("dqn-er", batch_size=1, buffer_size=1), seed=0)
    rng = np.random.default_rng(0)
    agent.reset(random_obs(rng))
    before = weights(agent)
    with pytest.raises(DivergenceError):
        agent.step(agent.act(), math.nan, random_obs(rng), False, False)
    for a, b in zip(before, weights(agent), strict=True):
        assert torch.equal(a, b)


@pytest.mark.parametrize("preset", ["dqn-gem", "dqn-agem", "er-agem", "er-gem"])
def test_reference_gradients_are_refreshed_every_reference_period_updates(preset, monkeypatch):
    agent = make_agent(small(preset, reference_period=3, repeat_update=3), seed=0)
    episodic = agent.strategy.episodic
    fresh = []
    compute = episodic.compute_references
    monkeypatch.setattr(
        episodic, "compute_references", lambda model: fresh.append(agent.updates) or compute(model)
    )
    rng = np.random.default_rng(0)
    agent.on_subtask_start(0)
    agent.reset(random_obs(rng))
    drive(agent, rng, 4)
    assert fresh == list(range(12))  # no past yet: nothing to cache, asked at every update
    fresh.clear()
    agent.on_subtask_start(1)
    drive(agent, rng, 4, start=4)
    # the new sub-task drops the cache; then one fresh set per environment step (3 updates)
    assert fresh == [12, 15, 18, 21]


def test_gem_agent_projects_after_first_subtask():
    agent = make_agent(small("dqn-gem"), seed=0)
    rng = np.random.default_rng(0)
    agent.on_subtask_start(0)
    agent.reset(random_obs(rng))
    drive(agent, rng, 20)
    assert agent.strategy.episodic.projections == 0  # no earlier sub-task yet
    agent.on_subtask_start(1)
    drive(agent, rng, 30, start=20)
    assert agent.strategy.episodic.projections > 0
