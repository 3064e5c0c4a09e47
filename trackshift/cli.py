"""The `trackshift` command: one entry point, one sub-command per job.

Each sub-command lives in the module that owns the job and exposes ``main(argv) -> int``; this file
only dispatches, importing lazily so that ``trackshift tracks`` does not pay for torch or Zenoh.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Sequence

# name -> (module, function, one-line help)
COMMANDS: dict[str, tuple[str, str, str]] = {
    "up": ("trackshift.run.up", "main", "run a whole experiment: simulator, learner, evaluator"),
    "simulator": ("services.simulator.node", "main", "start the simulator service alone"),
    "learner": ("services.learner.node", "main", "start the learner service alone"),
    "evaluator": ("services.evaluator.node", "main", "start the evaluator service alone"),
    "tracks": ("services.simulator.cli", "tracks_main", "list the known tracks"),
    "preview": ("services.simulator.cli", "preview_main", "draw a track with the robot to a PNG"),
    "describe": (
        "trackshift.tools.describe",
        "main",
        "print a preset's resolved config and network",
    ),
    "report": (
        "trackshift.report.make",
        "main",
        "tables and figures from one or more run directories",
    ),
    "sweep": ("trackshift.run.sweep", "main", "run presets x seeds as parallel runs, then report"),
    "view": ("trackshift.tools.view", "main", "open a run's Rerun recordings in the viewer"),
    "play": ("trackshift.tools.play", "main", "run a trained policy in the env, reward per step"),
    "router": ("trackshift.tools.router", "main", "run a Zenoh router for multi-host deployments"),
    "bench": ("trackshift.tools.bench", "main", "benchmarks: simulator, Zenoh, end to end"),
    "ros2-bridge": (
        "trackshift.ros2.node",
        "main",
        "bridge a run and a ROS 2 graph over rmw_zenoh (topics; a robot as the env)",
    ),
    "health": (
        "trackshift.tools.health",
        "main",
        "exit 0 when a service's liveliness token is up (container healthchecks)",
    ),
}


def version() -> str:
    """The installed distribution's version (``pyproject.toml``'s, once installed)."""
    from importlib import metadata

    try:
        return metadata.version("trackshift")
    except metadata.PackageNotFoundError:
        return "unknown (not installed)"


def _usage() -> str:
    width = max(len(name) for name in COMMANDS)
    lines = ["usage: trackshift [--version] COMMAND [options]", "", "commands:"]
    lines += [f"  {name:<{width}}  {help_}" for name, (_, _, help_) in COMMANDS.items()]
    lines += [
        "",
        "`trackshift COMMAND --help` shows a command's options. Every command takes",
        "--log-level; list options take comma-separated values (--presets qtable,dqn-er).",
    ]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help", "help"):
        print(_usage())
        return 0
    if args[0] in ("-V", "--version"):
        print(f"trackshift {version()}")
        return 0
    name, rest = args[0], args[1:]
    if name not in COMMANDS:
        print(f"trackshift: unknown command {name!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    module_name, func_name, _ = COMMANDS[name]
    func = getattr(importlib.import_module(module_name), func_name)
    result = func(rest)
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
