import torch

from services.learner.training_network import make_network


def test_same_seed_same_weights_other_seed_differs():
    a, b, c = make_network(3), make_network(3), make_network(4)
    for pa, pb, pc in zip(a.parameters(), b.parameters(), c.parameters(), strict=True):
        assert torch.equal(pa, pb)
        assert not torch.equal(pa, pc)


def test_frames_sets_the_input_channels():
    assert make_network(0, frames=4)(torch.zeros(2, 4, 5, 100)).shape == (2, 9)
