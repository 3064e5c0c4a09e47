import numpy as np
import pytest

from services.policy.greedy import greedy_action
from services.policy.observation import FrameStack, Observation


def test_observation_validates_fields():
    with pytest.raises(ValueError, match="image"):
        Observation(np.zeros((5, 100, 3), dtype=np.float32), 10.0)
    with pytest.raises(ValueError, match="image"):
        Observation(np.zeros((100, 5, 3), dtype=np.uint8), 10.0)
    with pytest.raises(ValueError, match="deviation"):
        Observation(np.zeros((5, 100, 3), dtype=np.uint8), float("nan"))
    Observation(np.zeros((5, 100, 3), dtype=np.uint8), None)


def test_frame_stack_reset_push_and_scale():
    stack = FrameStack(3)
    white = np.full((5, 100, 3), 255, dtype=np.uint8)
    black = np.zeros((5, 100, 3), dtype=np.uint8)
    stack.reset(Observation(white, 1.0))
    x = stack.tensor_array()
    assert x.shape == (3, 5, 100) and x.dtype == np.float32
    assert np.all(x == 1.0)
    stack.push(Observation(black, 1.0))
    x = stack.tensor_array()
    assert np.all(x[:2] == 1.0) and np.all(x[2] == 0.0)
    pure_green = np.zeros((5, 100, 3), dtype=np.uint8)
    pure_green[..., 1] = 200
    assert int(FrameStack.gray(pure_green)[0, 0]) == (150 * 200 + 128) >> 8


def test_greedy_ties_random_but_seeded():
    q = [0.0] * 9
    a = [greedy_action(q, np.random.default_rng(5)) for _ in range(1)]
    rng1, rng2 = np.random.default_rng(5), np.random.default_rng(5)
    seq1 = [greedy_action(q, rng1) for _ in range(50)]
    seq2 = [greedy_action(q, rng2) for _ in range(50)]
    assert seq1 == seq2 and len(set(seq1)) > 3
    assert a[0] == seq1[0]
    assert greedy_action(np.array([0.0, 2.0, 1.0]), rng1) == 1
