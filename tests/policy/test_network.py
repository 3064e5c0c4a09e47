import torch
import torch.nn.functional as F

from protocol.actions import N_ACTIONS
from services.policy.network import (
    INPUT_SHAPE,
    N_PARAMETERS,
    PairMaxPool,
    QNetwork,
    count_parameters,
    describe_network,
)


def test_parameter_count_is_the_paper_s():
    net = QNetwork()
    assert count_parameters(net) == N_PARAMETERS == 48_613
    layer_counts = [sum(p.numel() for p in m.parameters()) for m in [*net.features, *net.head]]
    assert [c for c in layer_counts if c] == [368, 1936, 35300, 10100, 909]


def test_output_shape():
    assert QNetwork()(torch.zeros(4, *INPUT_SHAPE)).shape == (4, N_ACTIONS)


def test_pair_pool_equals_max_pool():
    x = torch.randn(5, 8, 3, 96)
    assert torch.equal(PairMaxPool()(x), F.max_pool2d(x, (1, 2)))
    odd = torch.randn(2, 4, 1, 45)
    assert torch.equal(PairMaxPool()(odd), F.max_pool2d(odd, (1, 2)))


def test_describe_ends_with_total():
    text = describe_network(QNetwork())
    assert text.splitlines()[-1] == "parameters: 48613"
    assert "16x1x22" in text and "352" in text


def test_forward_equals_the_layer_stack():
    net = QNetwork()
    x = torch.rand(3, *INPUT_SHAPE)
    torch.testing.assert_close(net(x), net.head(net.features(x)), rtol=0, atol=0)
