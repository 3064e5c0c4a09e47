"""The hot path's shortcuts compute what the plain computation does (up to summation order).

Each test runs the fast path and the reference (no target cache, torch's default convolution
kernels, a fresh full forward pass) on the same small case and compares.
"""

import numpy as np
import pytest
import torch

from services.learner.agents import make_agent
from services.learner.dqn import DQNAgent, td_targets
from services.learner.replay import Batch, Source, TransitionStore
from services.learner.training_network import MKLDNN_MIN_BATCH, conv_backend, make_network

from .helpers import drive, random_obs, random_transition, small_preset

TIGHT = {"rtol": 1e-5, "atol": 1e-6}


def small(preset, **overrides):
    return small_preset(preset, **{"target_update_period": 7, **overrides})


class ReferenceAgent(DQNAgent):
    """The computation before the shortcuts: every target value recomputed for every batch."""

    cache_targets = False


def train_two_subtasks(agent, steps=30):
    rng = np.random.default_rng(0)
    agent.on_subtask_start(0)
    agent.reset(random_obs(rng))
    drive(agent, rng, steps)
    agent.on_subtask_end(0)
    agent.on_subtask_start(1)
    drive(agent, rng, steps, start=steps)
    return [p.detach().clone() for p in agent.online.parameters()]


@pytest.mark.parametrize(
    "preset", ["dqn-er", "ddqn-er", "dqn-gem", "dqn-agem", "dqn-nsr", "er-agem", "er-gem"]
)
def test_training_with_target_cache_equals_reference(preset):
    config = small(preset)
    fast = train_two_subtasks(make_agent(config, seed=5))
    reference = train_two_subtasks(ReferenceAgent(config, seed=5))
    for a, b in zip(fast, reference, strict=True):
        torch.testing.assert_close(a, b, **TIGHT)


def test_cached_target_values_equal_a_fresh_forward_and_expire_on_target_copy():
    agent = make_agent(small("ddqn-er"), seed=3)
    rng = np.random.default_rng(1)
    store = TransitionStore(10, 3)
    for i in range(10):
        store.put(i, random_transition(rng))
    idx = np.array([3, 1, 3, 7])  # a repeated slot, as sampling with replacement draws
    batch = store.gather(idx)
    cached = agent.target_q(batch)
    torch.testing.assert_close(cached, agent.target(batch.next_obs).detach(), **TIGHT)
    assert (store.q_version[[1, 3, 7]] == agent.target_version).all()
    assert (store.q_version[[0, 2]] == -1).all()
    y_fast = td_targets(batch, agent.online, agent.target, 0.75, True, cached)
    y_ref = td_targets(batch, agent.online, agent.target, 0.75, True)
    torch.testing.assert_close(y_fast, y_ref, **TIGHT)
    # a changed target network must not be served stale values
    with torch.no_grad():
        for p in agent.target.parameters():
            p.add_(0.1)
    agent.target_version += 1
    torch.testing.assert_close(
        agent.target_q(store.gather(idx)), agent.target(batch.next_obs).detach(), **TIGHT
    )
    # rewriting a slot invalidates its entry only
    store.put(7, random_transition(rng))
    assert store.q_version[7] == -1 and store.q_version[3] == agent.target_version


def test_batches_keep_their_sources_through_cat_and_the_float_copy_is_exact():
    rng = np.random.default_rng(2)
    store = TransitionStore(5, 3)
    ts = [random_transition(rng) for _ in range(5)]
    for i, t in enumerate(ts):
        store.put(i, t)
    a, b = store.gather(np.array([0, 4])), store.gather(np.array([2]))
    both = Batch.cat(a, b)
    assert [s.n for s in both.sources] == [2, 1]
    assert Batch.cat(Batch.of(ts[0]), b).sources == ()  # unknown origin: no cache use
    for k, i in enumerate([0, 4, 2]):
        plain = Batch.of(ts[i])
        assert torch.equal(both.obs[k], plain.obs[0])
        assert torch.equal(both.next_obs[k], plain.next_obs[0])
    view = store.view()
    assert torch.equal(view.obs, store.all().obs) and view.sources[0] == Source(
        store, view.sources[0].idx, 5
    )


def test_target_cache_survives_a_checkpoint_round_trip():
    rng = np.random.default_rng(3)
    store = TransitionStore(6, 3)
    for i in range(4):
        store.put(i, random_transition(rng))
    store.q_next[:4] = rng.normal(size=(4, 9))
    store.q_version[:4] = [2, 2, -1, 1]
    back = TransitionStore.from_state_dict(store.state_dict(), 3)
    assert np.array_equal(back.q_version[:4], store.q_version[:4])
    assert np.array_equal(back.q_next[:4], store.q_next[:4])
    assert back.obs_f is not None and np.array_equal(back.obs_f[:4], store.obs_f[:4])
    old = store.state_dict()  # as written before the cache was checkpointed: refused
    del old["q_next"], old["q_version"]
    with pytest.raises(KeyError, match="q_next"):
        TransitionStore.from_state_dict(old, 3)


@pytest.mark.parametrize("batch", [2, MKLDNN_MIN_BATCH])
def test_conv_backend_choice_gives_the_same_gradients(batch):
    net = make_network(4)
    x = torch.rand(batch, 3, 5, 100)

    def grads():
        for p in net.parameters():
            p.grad = None
        net(x).square().sum().backward()
        return [p.grad.clone() for p in net.parameters()]

    reference = grads()
    with conv_backend(batch):
        chosen = grads()
    assert torch._C._get_mkldnn_enabled()  # restored afterwards
    for a, b in zip(chosen, reference, strict=True):
        torch.testing.assert_close(a, b, **TIGHT)


def test_big_inference_batch_equals_small_batches():
    net = make_network(6)
    x = torch.rand(300, 3, 5, 100)  # above CHANNELS_LAST_MIN_BATCH
    with torch.inference_mode():
        whole = net(x)
        parts = torch.cat([net(x[i : i + 50]) for i in range(0, 300, 50)])
    torch.testing.assert_close(whole, parts, **TIGHT)
