"""Named learner configurations (the paper's models and methods).

Learning rates: the paper's grid is 0.5/0.1 for Q-tables and 1e-2/1e-3 for the DQNs. We take 0.5 for
the Q-tables (the brief's choice) and 1e-2 for every DQN: with plain SGD and rewards of magnitude
<= 1, 1e-3 moves the network ten times more slowly, which 50,000 steps a sub-task cannot afford
(see bench/learn_straight.py to compare). CL presets follow the paper's note that "Q-Tables and the
CL methods use single samples per update": the current transition as a batch of 1, repeat update 3,
memories of 1,000 transitions (a tenth of ER's 10,000). ``dqn-online`` is that update with no
memory at all (its ``buffer_size`` unused). ``er-agem`` and ``er-gem`` are ``dqn-er``'s update
projected against an episodic memory of ``episodic_size`` 1,000 beside ER's 10,000 reservoir.

Speedy Q-learning takes 0.1, the grid's other value: with a constant step of 1/2 its update
a (TQ_prev - Q) + (1 - a)(TQ - TQ_prev) is (TQ - Q) / 2, exactly Watkins' with lr 0.5, so a
speedy preset at 0.5 would repeat the ``qtable`` run bit for bit (a benchmark noticed).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from services.common.config_file import ConfigError
from services.learner.config import LearnerConfig

_QTABLE = LearnerConfig(algorithm="qtable", lr=0.5, batch_size=1, method="none", buffer_size=1)
_ER = LearnerConfig(algorithm="dqn", lr=1e-2, batch_size=16, method="er", buffer_size=10_000)
_CL = LearnerConfig(algorithm="dqn", lr=1e-2, batch_size=1, repeat_update=3, buffer_size=1_000)

# dataclasses.replace, not LearnerConfig.replace: validating a deep method imports the strategies
# and so torch, which importing the presets (every CLI command) must not; get_preset validates.
_variant = dataclasses.replace

PRESETS: dict[str, LearnerConfig] = {
    "qtable": _QTABLE,
    "qtable-speedy": _variant(_QTABLE, qtable_update="speedy", lr=0.1),
    "dqn-er": _ER,
    "ddqn-er": _variant(_ER, algorithm="double"),
    "dqn-gem": _variant(_CL, method="gem"),
    "dqn-agem": _variant(_CL, method="agem"),
    "dqn-nsr": _variant(_CL, method="nsr"),
    "dqn-ewc": _variant(_ER, method="ewc"),
    # the CL presets' update without a memory: fine-tuning, the lower bound of the benchmark
    "dqn-online": _variant(_CL, method="none"),
    "er-agem": _variant(_ER, method="er-agem"),
    "er-gem": _variant(_ER, method="er-gem"),
}
"""name -> config (unvalidated, method settings at their defaults); the values are shared, use
:func:`get_preset` to get a private, validated copy."""


def get_preset(name: str, overrides: Mapping[str, Any] | None = None) -> LearnerConfig:
    """A preset's config with ``overrides`` applied and validated.

    :param name: a key of :data:`PRESETS`.
    :param overrides: field -> value (unknown fields are refused).
    :raises ConfigError: for an unknown preset (listing the known ones) or a bad override.
    """
    if name not in PRESETS:
        raise ConfigError.of_field(
            "preset", f"unknown preset {name!r}; known: {', '.join(PRESETS)}"
        )
    return LearnerConfig.from_mapping(dict(overrides or {}), base=PRESETS[name])
