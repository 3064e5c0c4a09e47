"""The Q-network of the deep learners (docs/METHODS.md; the paper's Tab. "cnn_network").

input 3 x 5 x 100 -> conv 8 (3, 5) -> max-pool (1, 2) -> ReLU -> conv 16 (3, 5) -> max-pool (1, 2)
-> ReLU -> flatten 352 -> dense 100 -> ReLU -> dense 100 -> ReLU -> dense 9 (linear).
Parameters: 368 + 1,936 + 35,300 + 10,100 + 909 = 48,613.

Why 8 and 16 filters: the paper's table prints 4 and 8 filters, but its own parameter counts (368
and 1,936 for the two convolutions, flatten 352, total 48,613) only add up with 8 and 16; with 4
and 8 the network has 29,381 parameters. The counts are the more specific
statement, so we build 8/16.

Why no ``max_pool2d``: on torch CPU a (1, 2) max-pool takes a slow path (0.2-0.3 ms a call on a
reference build of the same network, one core, torch 2.13 CPU). Pairing neighbouring columns with a
reshape and taking their max computes the same values. Measured at batch 16 (one thread): without
gradient ``torch.maximum`` of the even and odd columns is fastest (24 us against 117 us for
max_pool2d); with gradient, ``max`` over a trailing pair dimension is (forward + backward 206 us
against 328 us for max_pool2d and 685 us for ``torch.maximum``, whose backward builds masks). Both
give identical values; the gradient reaches the larger element of each pair (the first on an exact
tie), as with max-pool.
"""

from __future__ import annotations

from typing import cast

import torch
import torch.nn.functional as F
from torch import nn

from protocol.actions import N_ACTIONS
from protocol.messages import IMAGE_SHAPE

INPUT_SHAPE = (3, IMAGE_SHAPE[0], IMAGE_SHAPE[1])
"""(frames, rows, columns) of the state tensor: 3 stacked grayscale camera frames."""
FILTERS = (8, 16)
"""Filters of the two convolutions (see the module docstring for why not the paper's 4/8)."""
N_PARAMETERS = 48_613
"""The parameter count the paper's table gives."""


CHANNELS_LAST_MIN_BATCH = 256
"""Forward passes without gradient of at least this many states (NSR+ scoring its buffer) run on a
channels-last copy of the input: oneDNN's convolutions are faster in that layout (batch 1,000, one
thread: 10.3-10.7 ms including the copy against 12.7-13.4 ms). Same values up to summation order."""


class PairMaxPool(nn.Module):
    """Max over non-overlapping column pairs: ``max_pool2d(kernel=(1, 2))`` without its slow path.

    An odd last column is dropped, as max-pool without padding does.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        width = x.shape[-1] // 2
        if x.requires_grad and torch.is_grad_enabled():
            return torch.unflatten(x[..., : 2 * width], -1, (width, 2)).max(dim=-1).values
        return torch.maximum(x[..., 0 : 2 * width : 2], x[..., 1 : 2 * width : 2])


class QNetwork(nn.Module):
    """The paper's CNN: a (batch, 3, 5, 100) float state in [0, 1] -> (batch, 9) Q-values.

    :param frames: stacked frames in the input (the paper's 3).
    :param n_actions: outputs (the paper's 9).
    """

    def __init__(self, frames: int = INPUT_SHAPE[0], n_actions: int = N_ACTIONS) -> None:
        super().__init__()
        self.frames = frames
        self.n_actions = n_actions
        self.features = nn.Sequential(
            nn.Conv2d(frames, FILTERS[0], kernel_size=(3, 5)),
            PairMaxPool(),
            nn.ReLU(),
            nn.Conv2d(FILTERS[0], FILTERS[1], kernel_size=(3, 5)),
            PairMaxPool(),
            nn.ReLU(),
            nn.Flatten(),
        )
        self.head = nn.Sequential(
            nn.Linear(352, 100),
            nn.ReLU(),
            nn.Linear(100, 100),
            nn.ReLU(),
            nn.Linear(100, n_actions),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # Written out with the functional ops (same layers, same result as running the two
        # Sequentials): skipping 13 module dispatches saves about 0.1 ms of a training step.
        conv1, conv2 = cast(nn.Conv2d, self.features[0]), cast(nn.Conv2d, self.features[3])
        pool = self.features[1]
        fc1, fc2 = cast(nn.Linear, self.head[0]), cast(nn.Linear, self.head[2])
        out = cast(nn.Linear, self.head[4])
        if x.shape[0] >= CHANNELS_LAST_MIN_BATCH and not torch.is_grad_enabled():
            x = x.contiguous(memory_format=torch.channels_last)
        x = F.relu(pool(F.conv2d(x, conv1.weight, conv1.bias)))
        x = F.relu(pool(F.conv2d(x, conv2.weight, conv2.bias))).flatten(1)
        x = F.relu(F.linear(x, fc1.weight, fc1.bias))
        x = F.relu(F.linear(x, fc2.weight, fc2.bias))
        return F.linear(x, out.weight, out.bias)


def count_parameters(net: nn.Module) -> int:
    """Number of trainable parameters of ``net``."""
    return sum(p.numel() for p in net.parameters() if p.requires_grad)


def describe_network(net: QNetwork) -> str:
    """The network layer by layer with output shapes and parameter counts.

    The last line reads ``parameters: <total>`` (48613 for the paper's network).

    :param net: the network to describe.
    """
    x = torch.zeros(1, net.frames, *INPUT_SHAPE[1:])
    rows = [("input", "", tuple(x.shape[1:]), 0)]
    with torch.no_grad():
        for module in [*net.features, *net.head]:
            x = module(x)
            params = sum(p.numel() for p in module.parameters())
            rows.append((type(module).__name__, _layer_detail(module), tuple(x.shape[1:]), params))
    lines = [f"{'layer':<14}{'detail':<26}{'output':<16}{'params':>8}"]
    for name, detail, shape, params in rows:
        lines.append(f"{name:<14}{detail:<26}{'x'.join(map(str, shape)):<16}{params:>8}")
    lines.append(f"parameters: {count_parameters(net)}")
    return "\n".join(lines)


def _layer_detail(module: nn.Module) -> str:
    if isinstance(module, nn.Conv2d):
        return f"{module.out_channels} filters, kernel {tuple(module.kernel_size)}"
    if isinstance(module, nn.Linear):
        return f"{module.in_features} -> {module.out_features}"
    if isinstance(module, PairMaxPool):
        return "max over (1, 2)"
    return ""
