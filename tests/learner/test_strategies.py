import itertools

import numpy as np
import pytest
import torch

from services.learner.config import LearnerConfig
from services.learner.replay import Batch, PartitionedMemory, ReservoirBuffer, Transition
from services.learner.strategies import STRATEGIES
from services.learner.strategies.agem import project_agem
from services.learner.strategies.gem import project_gem

from .helpers import random_transition


def tiny(i: int, reward: float = 0.0) -> Transition:
    s = np.full((3, 5, 100), i % 256, dtype=np.uint8)
    return Transition(s, i % 9, reward, s, False)


def test_reservoir_keeps_every_item_with_equal_probability():
    n_items, capacity, trials = 40, 10, 4000
    counts = np.zeros(n_items)
    rng = np.random.default_rng(123)
    for _ in range(trials):
        buf = ReservoirBuffer(capacity, 3, rng)
        for i in range(n_items):
            # the item id rides in the reward: float32 holds small ints exactly
            buf.add(tiny(i, reward=float(i)))
        kept = buf.store.rewards[: len(buf)].astype(int)
        assert len(set(kept.tolist())) == capacity
        counts[kept] += 1
    expected = trials * capacity / n_items
    chi2 = float(((counts - expected) ** 2 / expected).sum())
    # 39 degrees of freedom: mean 39, the 0.999 quantile is about 72.
    assert chi2 < 80, chi2
    # a biased rule (e.g. always replacing slot 0) would give a huge statistic
    assert counts.min() > 0.8 * expected


def test_shrinking_an_under_full_reservoir_leaves_room_up_to_the_new_capacity():
    buf = ReservoirBuffer(10, 3, np.random.default_rng(0))
    for i in range(4):
        buf.add(tiny(i))
    buf.shrink(6)
    assert (buf.store.capacity, len(buf)) == (6, 4)
    for i in range(4, 30):  # used to fail: the arrays had been cut to the 4 kept slots
        buf.add(tiny(i))
    assert len(buf) == 6


def test_partitioned_memory_shares():
    rng = np.random.default_rng(0)
    mem = PartitionedMemory(12, 3, rng)
    mem.open(0)
    for i in range(50):
        mem.add(tiny(i))
    assert len(mem.partitions[0]) == 12
    mem.open(1)
    assert len(mem.partitions[0]) == 6 and mem.partitions[1].store.capacity == 6
    for i in range(50):
        mem.add(tiny(100 + i))
    mem.open(2)
    assert [len(mem.partitions[i]) for i in range(3)] == [4, 4, 0]
    assert [len(p) for p in mem.past()] == [4, 4]
    batch = mem.sample_past(5)
    assert len(batch) == 5
    assert len(mem.sample_past(0)) == 8


def solve_primal_by_active_sets(g, G, margin):
    """min_z 1/2|z-g|^2 - margin 1'Gz  s.t.  Gz >= 0, by enumerating active sets (small k).

    Stationarity: z = g + margin G'1 + G_A' lam_A with G_A z = 0 and lam_A >= 0.
    """
    k = G.shape[0]
    base = g + margin * G.sum(axis=0)
    best, best_val = None, np.inf
    for r in range(k + 1):
        for active in itertools.combinations(range(k), r):
            A = G[list(active)]
            if r:
                lam = np.linalg.solve(A @ A.T, -(A @ base))
                if (lam < -1e-10).any():
                    continue
                z = base + A.T @ lam
            else:
                z = base
            if (G @ z < -1e-8).any():
                continue
            val = 0.5 * np.sum((z - g) ** 2) - margin * np.sum(G @ z)
            if val < best_val:
                best, best_val = z, val
    return best


@pytest.mark.parametrize("seed", range(8))
def test_gem_projection_satisfies_constraints_and_matches_independent_qp(seed):
    rng = np.random.default_rng(seed)
    k, p = 3, 12
    G = rng.normal(size=(k, p))
    g = -G.sum(axis=0) + 0.3 * rng.normal(size=p)  # conflicts with the memories
    assert (G @ g < 0).any()
    z = project_gem(g, G, margin=0.5, eps=0.0)
    assert (G @ z >= -1e-8).all()
    reference = solve_primal_by_active_sets(g, G, 0.5)
    np.testing.assert_allclose(z, reference, atol=1e-7)
    # with the authors' ridge the constraints hold up to O(eps)
    z_eps = project_gem(g, G, margin=0.5)
    assert (G @ z_eps >= -1e-2 * np.abs(z_eps).max()).all()


def test_agem_closed_form_and_no_conflict_untouched():
    g = torch.tensor([1.0, -2.0, 0.5])
    g_ref = torch.tensor([0.0, 1.0, 1.0])
    out = project_agem(g, g_ref)
    expected = g - (torch.dot(g, g_ref) / torch.dot(g_ref, g_ref)) * g_ref
    torch.testing.assert_close(out, expected)
    assert abs(float(torch.dot(out, g_ref))) < 1e-6
    friendly = torch.tensor([0.0, 2.0, 1.0])
    assert project_agem(friendly, g_ref) is friendly


def reward_as_loss(batch: Batch) -> torch.Tensor:
    """A fake TD loss: each transition's loss is its reward (fixed, known ranking)."""
    return batch.rewards.to(torch.float64)


def test_nsr_keeps_exactly_the_m_highest_loss_transitions():
    config = LearnerConfig(method="nsr", buffer_size=20, batch_size=1, repeat_update=3)
    rng = np.random.default_rng(0)
    nsr = STRATEGIES["nsr"](config, rng, reward_as_loss)
    rewards = rng.permutation(200).astype(float)
    for r in rewards:
        t = random_transition(rng, reward=float(r))
        nsr.on_transition(t)
        for _ in range(config.repeat_update):
            batch = nsr.build_batch(Batch.of(t))
            assert len(batch) == 2
    kept = sorted(nsr.store.rewards[: nsr.store.size].tolist())
    assert kept == sorted(rewards)[-20:]


def test_er_batches_come_from_the_buffer():
    config = LearnerConfig(method="er", buffer_size=30, batch_size=8)
    rng = np.random.default_rng(0)
    er = STRATEGIES["er"](config, rng, reward_as_loss)
    seen = set()
    for i in range(100):
        t = tiny(i, reward=float(i))
        seen.add(float(i))
        er.on_transition(t)
        batch = er.build_batch(Batch.of(t))
        assert len(batch) == 8
        assert set(batch.rewards.tolist()) <= seen
