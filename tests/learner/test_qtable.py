import numpy as np
import pytest

from services.learner.agents import make_agent
from services.learner.epsilon import InverseTaskDecay
from services.learner.presets import get_preset
from services.policy.greedy import GreedyPolicy
from services.policy.observation import DeviationBins, Observation
from services.policy.snapshot import read_weights

IMG = np.zeros((5, 100, 3), dtype=np.uint8)


def obs(d):
    return Observation(IMG, d)


def test_bins():
    bins = DeviationBins(33)
    assert bins.encode(0.0) == 0
    assert bins.encode(100.0) == 32
    assert bins.encode(50.0) == 16
    assert bins.encode(None) == 32
    assert bins.encode(-5.0) == 0 and bins.encode(130.0) == 32
    # equal bins of width 2/33 in normalised deviation: d = 50 + 50 * x
    assert bins.encode(50 + 50 * (-1 + 2 / 33 * 5 + 1e-9)) == 5
    assert bins.encode(50 + 50 * (-1 + 2 / 33 * 5 - 1e-9)) == 4


def test_watkins_by_hand():
    agent = make_agent(get_preset("qtable", {"lr": 0.5, "gamma": 0.75}), seed=0)
    bins = agent.bins
    s, s2 = bins.encode(50.0), bins.encode(10.0)
    agent.q[s2][4] = 2.0
    agent.q[s][3] = 1.0
    agent.reset(obs(50.0))
    agent.step(3, 0.25, obs(10.0), terminated=False, truncated=False)
    assert agent.q[s][3] == pytest.approx(0.5 * 1.0 + 0.5 * (0.25 + 0.75 * 2.0))
    assert agent.state == s2
    # terminal: target is the reward alone
    agent.q[s2][0] = 1.0
    agent.step(0, -1.0, obs(None), terminated=True, truncated=False)
    assert agent.q[s2][0] == pytest.approx(0.5 * 1.0 + 0.5 * -1.0)
    # truncated bootstraps
    agent.reset(obs(50.0))
    before = agent.q[s][3]
    agent.step(3, 0.1, obs(10.0), terminated=False, truncated=True)
    assert agent.q[s][3] == pytest.approx(0.5 * before + 0.5 * (0.1 + 0.75 * 2.0))


def speedy_reference(transitions, alpha_of, n_bins=33, gamma=0.75):
    """Synchronous-table reading of Azar et al.: keep full copies of Q_k and Q_{k-1}."""
    q = np.zeros((n_bins, 9))
    q_prev = q.copy()
    visits = np.zeros((n_bins, 9), dtype=int)
    for s, a, r, s2, term in transitions:
        tq = r if term else r + gamma * q[s2].max()
        tqp = r if term else r + gamma * q_prev[s2].max()
        alpha = alpha_of(visits[s, a])
        new = q[s, a] + alpha * (tqp - q[s, a]) + (1 - alpha) * (tq - tqp)
        q_prev = q.copy()
        q[s, a] = new
        visits[s, a] += 1
    return q


@pytest.mark.parametrize("alpha", ["constant", "azar"])
def test_speedy_equals_reference(alpha):
    config = get_preset("qtable-speedy", {"speedy_alpha": alpha, "lr": 0.5})
    agent = make_agent(config, seed=0)
    rng = np.random.default_rng(1)
    # a small state space so that entries are revisited and Q_prev matters
    ds = [float(rng.choice([10.0, 50.0, 90.0])) for _ in range(301)]
    agent.reset(obs(ds[0]))
    transitions = []
    for i in range(300):
        a = int(rng.integers(0, 3))
        r = float(rng.uniform(-0.5, 0.5))
        term = i % 37 == 36
        transitions.append((agent.bins.encode(ds[i]), a, r, agent.bins.encode(ds[i + 1]), term))
        agent.step(a, r, obs(ds[i + 1]), term, False)
        if term:
            agent.reset(obs(ds[i + 1]))
    alpha_of = (lambda k: 0.5) if alpha == "constant" else (lambda k: 1.0 / (k + 1))
    np.testing.assert_allclose(agent.q_array(), speedy_reference(transitions, alpha_of), rtol=1e-12)


def test_speedy_first_update_by_hand():
    agent = make_agent(get_preset("qtable-speedy", {"lr": 0.5}), seed=0)
    s2 = agent.bins.encode(10.0)
    agent.reset(obs(50.0))
    s = agent.state
    agent.step(2, 0.4, obs(10.0), False, False)  # Q = Q_prev = 0: Q <- 0.5 * 0.4
    assert agent.q[s][2] == pytest.approx(0.2)
    agent.reset(obs(50.0))
    agent.q[s2][1] = 0.0
    agent.step(2, 0.4, obs(10.0), False, False)
    # Q_prev(s,2) = 0, Q(s,2) = 0.2; T Q = T Q_prev = 0.4 (s2 untouched)
    assert agent.q[s][2] == pytest.approx(0.2 + 0.5 * (0.4 - 0.2))


def test_epsilon_schedule():
    sched = InverseTaskDecay(0.005, 0.001)
    assert sched.value == 1.0
    sched.on_subtask_start(0)
    sched.step()
    assert sched.value == pytest.approx(0.999)
    for _ in range(999):
        sched.step()
    assert sched.value == pytest.approx(0.999**1000)
    sched.on_subtask_start(2)
    assert sched.value == pytest.approx(1 / 3)
    for _ in range(20_000):
        sched.step()
    assert sched.value == 0.005


def test_agent_epsilon_follows_subtasks():
    agent = make_agent(get_preset("qtable"), seed=0)
    agent.on_subtask_start(1)
    assert agent.epsilon == pytest.approx(0.5)
    agent.reset(obs(50.0))
    agent.step(agent.act(), 0.1, obs(50.0), False, False)
    assert agent.epsilon == pytest.approx(0.5 * 0.999)


def test_random_tie_break_not_first_index():
    agent = make_agent(get_preset("qtable", {"epsilon_min": 0.0}), seed=0)
    agent.schedule.value = 0.0
    agent.schedule.minimum = 0.0
    agent.reset(obs(50.0))
    picks = {agent.act() for _ in range(200)}
    assert picks == set(range(9))


def test_snapshot_policy_acts_like_agent_greedy():
    agent = make_agent(get_preset("qtable"), seed=3)
    rng = np.random.default_rng(0)
    agent.reset(obs(50.0))
    for _ in range(3000):
        agent.step(
            agent.act(),
            float(rng.uniform(-0.5, 0.5)),
            obs(float(rng.uniform(0, 100))),
            False,
            False,
        )
    snap = agent.snapshot()
    policy = GreedyPolicy.from_snapshot(snap.kind, snap.metadata, snap.weights, seed=0)
    for d in np.linspace(0, 100, 60):
        o = obs(float(d))
        agent.reset(o)
        row = agent.q[agent.state]
        if row.count(max(row)) == 1:
            assert policy.act(o) == agent.greedy() == int(np.argmax(row))
    q = agent.q_array()
    back = read_weights(snap.weights, {"q": (q.dtype, q.shape)})["q"]
    assert back.tobytes() == q.tobytes()  # the table bit for bit


def test_state_dict_round_trip_resumes_identically():
    config = get_preset("qtable-speedy", {"speedy_alpha": "azar"})
    rng_a = np.random.default_rng(5)
    a = make_agent(config, seed=1)
    a.reset(obs(40.0))
    seq = [(float(rng_a.uniform(0, 100)), float(rng_a.uniform(-0.5, 0.5))) for _ in range(400)]
    for d, r in seq[:200]:
        a.step(a.act(), r, obs(d), False, False)
    b = make_agent(config, seed=99)
    b.load_state_dict(a.state_dict())
    for d, r in seq[200:]:
        x, y = a.act(), b.act()
        assert x == y
        a.step(x, r, obs(d), False, False)
        b.step(y, r, obs(d), False, False)
    np.testing.assert_array_equal(a.q_array(), b.q_array())


def test_load_refuses_other_config():
    a = make_agent(get_preset("qtable"), seed=1)
    b = make_agent(get_preset("qtable", {"lr": 0.1}), seed=1)
    with pytest.raises(ValueError, match="lr"):
        b.load_state_dict(a.state_dict())
