"""`trackshift view RUN_DIR`: open a run's Rerun recordings in the viewer.

A run keeps its recordings in ``RUN_DIR/recordings/*.rrd``. This command finds them and spawns the
``rerun`` viewer that ships in the rerun-sdk wheel on all of them at once (files of one run share a
recording id, so the viewer shows them as one recording). ``--print`` only lists them;
``--repair`` first rewrites files a killed process left without an RRD footer. The viewer's
servers listen on 127.0.0.1 unless ``--bind`` says otherwise.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

from services.common.options import add_log_level
from services.common.runtime import setup_logging
from trackshift.run.rundir import RECORDINGS


def find_recordings(run_dir: Path) -> list[Path]:
    """The ``.rrd`` files of a run, sorted by name.

    :param run_dir: a run directory (its ``recordings/`` folder is searched), a ``recordings/``
        folder itself, or a single ``.rrd`` file.
    :raises FileNotFoundError: when the path does not exist or holds no recording.
    """
    run_dir = Path(run_dir)
    if run_dir.is_file():
        if run_dir.suffix != ".rrd":
            raise FileNotFoundError(f"{run_dir} is not a .rrd file")
        return [run_dir]
    if not run_dir.is_dir():
        raise FileNotFoundError(f"no such run directory: {run_dir}")
    folder = run_dir / RECORDINGS
    if not folder.is_dir() and run_dir.name == RECORDINGS:
        folder = run_dir
    files = sorted(p for p in folder.glob("*.rrd") if p.is_file())
    if not files:
        raise FileNotFoundError(
            f"no recordings in {folder} (expected *.rrd files; was the run started with "
            "recordings enabled?)"
        )
    return files


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="trackshift view", description="Open a run's Rerun recordings in the viewer."
    )
    parser.add_argument("run_dir", type=Path, help="run directory (or a recordings/ dir or .rrd)")
    parser.add_argument(
        "--print", action="store_true", dest="print_only", help="only list the recordings"
    )
    parser.add_argument(
        "--repair",
        action="store_true",
        help="rewrite recordings without an RRD footer (left by a killed run) before opening",
    )
    parser.add_argument(
        "--web", action="store_true", help="serve the web viewer instead of the native one"
    )
    parser.add_argument(
        "--bind",
        default="127.0.0.1",
        metavar="ADDRESS",
        help="the address the viewer's servers (the web viewer's HTTP and gRPC) listen on "
        "(default 127.0.0.1: this machine only; 0.0.0.0 opens them to the network)",
    )
    parser.add_argument(
        "--rerun",
        type=Path,
        default=None,
        help="the rerun executable (default: the one in the rerun-sdk wheel)",
    )
    add_log_level(parser)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``trackshift view``.

    :param argv: the arguments after ``view``.
    :returns: 0 on success, 1 when no recording is found or the viewer fails, 2 on bad usage.
    """
    args = _parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    setup_logging("view", args.log_level)
    try:
        files = find_recordings(args.run_dir)
    except FileNotFoundError as err:
        print(f"trackshift view: {err}", file=sys.stderr)
        return 1
    if args.print_only:
        for path in files:
            print(path)
        return 0

    # Imported here: listing files must not pay for rerun.
    from trackshift.tools.rrd import repair_recording, rerun_executable, verify_recording

    if args.repair:
        for path in files:
            ok, _ = verify_recording(path)
            if not ok:
                repair_recording(path)
                print(f"repaired {path}", file=sys.stderr)

    try:
        exe = args.rerun if args.rerun is not None else rerun_executable()
    except FileNotFoundError as err:
        print(f"trackshift view: {err}", file=sys.stderr)
        return 1
    cmd = [str(exe), "--bind", args.bind, *(["--web-viewer"] if args.web else []), *map(str, files)]
    if not args.web and sys.platform.startswith("linux"):
        if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            print(
                "trackshift view: no DISPLAY; the native viewer may fail (try --web)",
                file=sys.stderr,
            )
    try:
        return subprocess.call(cmd)
    except OSError as err:
        print(f"trackshift view: could not start {exe}: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
