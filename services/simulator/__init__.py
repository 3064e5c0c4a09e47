"""The simulated world of trackshift: pure logic (no Zenoh), plus ``node.py`` for Zenoh I/O.

Modules: ``tracks`` (tracks as data), ``floor`` (the line-coverage mask), ``camera`` (image and
deviation), ``reward``, ``robot`` (the 3pi in pymunk), ``scenes``, ``world`` (fidelity knobs),
``sim`` (``Simulation``), ``env`` (the gymnasium env), ``schedule`` (sub-task schedules).

Importing this package (``import trackshift`` does) registers ``trackshift/LineFollower-v0`` with
gymnasium and stays light: it imports gymnasium's registry (numpy only, ~0.15 s), never torch or
Zenoh.
"""

from __future__ import annotations

ENV_ID = "trackshift/LineFollower-v0"
"""gymnasium id of :class:`services.simulator.env.LineFollowerEnv`."""


def register_envs() -> None:
    """Register :data:`ENV_ID` with gymnasium (idempotent).

    The entry point is a string, so gymnasium imports the env's module (pymunk, OpenCV) only when
    an env is made. gymnasium 1.x loads no plugins, hence no ``gymnasium.envs`` entry point:
    ``import trackshift``, or ``gymnasium.make("trackshift:trackshift/LineFollower-v0")``, which
    imports it, registers the env.
    """
    from gymnasium.envs.registration import register, registry

    if ENV_ID not in registry:
        register(
            id=ENV_ID,
            entry_point="services.simulator.env:LineFollowerEnv",
            disable_env_checker=False,
        )


register_envs()
