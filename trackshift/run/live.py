"""`trackshift up --rerun-spawn` / `--rerun-connect URL`: the run's recording also streamed live.

The evaluator writes its ``.rrd`` file either way; with one of these options it also streams the
same data to a Rerun viewer while the run goes (``trackshift evaluator --rerun-connect URL``,
`services.evaluator.recording.RunRecorder`'s ``live_url``). ``--rerun-spawn`` first starts the
viewer from the rerun-sdk wheel, its gRPC server on loopback only.
"""

from __future__ import annotations

import argparse
import dataclasses
import subprocess
import sys
import time

from services.common.config_file import ConfigError
from services.evaluator.settings import check_viewer_url, viewer_listening
from trackshift.experiment import Experiment

SPAWN_PORT = 9876
"""The port of a spawned viewer's gRPC server (Rerun's default)."""

SPAWN_WAIT_S = 20.0
"""How long a spawned viewer may take to listen before the run goes on without it."""


def _url(text: str) -> str:
    try:
        return check_viewer_url(text)
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc).split(": ", 1)[-1]) from None


def add_viewer_options(parser: argparse.ArgumentParser) -> None:
    """The two options, one or the other."""
    group = parser.add_mutually_exclusive_group()
    group.add_argument(
        "--rerun-spawn",
        action="store_true",
        help=f"start a Rerun viewer (gRPC on 127.0.0.1:{SPAWN_PORT}) and stream the recording "
        "to it while the run goes; the .rrd file is written either way",
    )
    group.add_argument(
        "--rerun-connect",
        metavar="URL",
        type=_url,
        help="stream the recording to the Rerun viewer at URL while the run goes "
        "(e.g. rerun+http://127.0.0.1:9876/proxy, what `rerun` prints when it starts)",
    )


def with_viewer(args: argparse.Namespace, exp: Experiment) -> Experiment:
    """The experiment with its evaluator streaming to the viewer the options name (a spawned
    one started now); as it is without them, or when the viewer cannot be started (said)."""
    url: str | None = getattr(args, "rerun_connect", None)
    if getattr(args, "rerun_spawn", False):
        url = spawn_viewer()
    if url is None:
        return exp
    return dataclasses.replace(exp, evaluator=dataclasses.replace(exp.evaluator, rerun_connect=url))


def viewer_args(exp: Experiment) -> list[str]:
    """The evaluator service's command-line flags for the experiment's live viewer."""
    url = exp.evaluator.rerun_connect
    return [] if url is None else ["--rerun-connect", url]


def spawn_viewer(port: int = SPAWN_PORT) -> str | None:
    """Start the rerun viewer (detached: it outlives the run), its gRPC server on loopback; its
    URL once it listens, None (said on stderr) when it cannot be started or does not listen."""
    from trackshift.tools.rrd import rerun_executable

    url = f"rerun+http://127.0.0.1:{port}/proxy"
    if viewer_listening(url):
        print(f"trackshift up: a Rerun viewer already listens on port {port}: streaming to it",
              file=sys.stderr)  # fmt: skip
        return url
    try:
        exe = rerun_executable()
        viewer = subprocess.Popen(
            [str(exe), "--bind", "127.0.0.1", "--port", str(port)],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )
    except (FileNotFoundError, OSError) as exc:
        print(f"trackshift up: --rerun-spawn: cannot start the viewer ({exc}); recording to "
              "the file only", file=sys.stderr)  # fmt: skip
        return None
    deadline = time.monotonic() + SPAWN_WAIT_S
    while time.monotonic() < deadline and viewer.poll() is None:
        if viewer_listening(url, 0.5):
            return url
        time.sleep(0.2)
    why = f"did not listen on port {port} within {SPAWN_WAIT_S:g} s" if viewer.poll() is None else (
        f"exited with status {viewer.returncode} (no display? `trackshift view --web` serves "
        "the file once the run is done)")  # fmt: skip
    print(f"trackshift up: --rerun-spawn: the viewer {why}; recording to the file only",
          file=sys.stderr)  # fmt: skip
    return None
