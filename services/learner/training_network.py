"""The learner's side of the Q-network: seeded initial weights and the convolution kernels of a
training batch. The network itself is :mod:`services.policy.network`, which frozen policies run.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager

import torch
from torch import nn

from services.policy.network import INPUT_SHAPE, QNetwork

MKLDNN_MIN_BATCH = 16
"""Batches below this size run their convolutions (forward and backward) on torch's native CPU
kernels instead of oneDNN: measured forward + backward (one thread) at batch 2 / 4 / 8 / 12:
0.45 / 0.52 / 0.68 / 1.0 ms native against 0.77 / 0.85 / 1.0 / 1.45 ms oneDNN; at 16 / 32 / 64
oneDNN wins (1.3 / 1.9 / 3.6 ms against 1.7 / 3.1 / 6.0). torch's own choice takes oneDNN from
batch 2 on. Both compute the same convolution; only the summation order differs."""


@contextmanager
def conv_backend(batch: int) -> Iterator[None]:
    """Run the block (a forward and its backward) with the faster convolution kernels for a batch
    of ``batch`` states (see :data:`MKLDNN_MIN_BATCH`); restores torch's setting afterwards.

    :param batch: the batch size of the forward / backward passes inside the block.
    """
    available: bool = torch.backends.mkldnn.is_available()
    previous = available and torch._C._get_mkldnn_enabled()
    wanted = previous and batch >= MKLDNN_MIN_BATCH
    if wanted == previous:
        yield
        return
    torch._C._set_mkldnn_enabled(wanted)
    try:
        yield
    finally:
        torch._C._set_mkldnn_enabled(previous)


def init_network(net: nn.Module, generator: torch.Generator) -> None:
    """Initialise every conv/dense layer as torch's default does, but from ``generator``.

    torch's own ``reset_parameters`` draws from the global RNG; drawing from a private generator
    keeps agents seeded independently of whatever else the process does.

    :param net: the network to initialise in place.
    :param generator: the seeded source of the initial weights.
    """
    with torch.no_grad():
        for module in net.modules():
            if isinstance(module, nn.Conv2d | nn.Linear):
                nn.init.kaiming_uniform_(module.weight, a=math.sqrt(5), generator=generator)
                if module.bias is not None:
                    fan_in = module.weight[0].numel()
                    bound = 1.0 / math.sqrt(fan_in)
                    nn.init.uniform_(module.bias, -bound, bound, generator=generator)


def make_network(seed: int, frames: int = INPUT_SHAPE[0]) -> QNetwork:
    """A freshly initialised :class:`QNetwork`, identical for an identical ``seed``.

    :param seed: seed of the initial weights.
    :param frames: stacked frames in the input.
    """
    net = QNetwork(frames=frames)
    init_network(net, torch.Generator().manual_seed(int(seed)))
    return net
