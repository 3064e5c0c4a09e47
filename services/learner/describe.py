"""Human-readable summary of a learner config (used by ``trackshift describe``)."""

from __future__ import annotations

from services.learner.config import LearnerConfig


def describe(config: LearnerConfig) -> str:
    """The resolved config, one field a line, and for deep algorithms the network table.

    :param config: the config to describe (validated first).
    """
    config.validate()
    values = config.to_dict()
    width = max(len(k) for k in values)
    lines = ["learner config:"] + [f"  {k:<{width}}  {v}" for k, v in values.items()]
    if config.algorithm != "qtable":
        from services.learner.training_network import make_network
        from services.policy.network import describe_network

        lines += ["", "network:", describe_network(make_network(0, frames=config.frame_stack))]
    else:
        lines += ["", f"Q-table: {config.n_bins} deviation bins x 9 actions"]
    return "\n".join(lines)
