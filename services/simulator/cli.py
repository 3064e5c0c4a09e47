"""``trackshift tracks`` and ``trackshift preview``: look at the tracks without running anything."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

import cv2
import numpy as np

from services.common.options import add_list, add_log_level
from services.common.runtime import setup_logging
from services.simulator.floor import floor_for
from services.simulator.scenes import SCENES, get_scene
from services.simulator.tracks import TRACK_PATH_ENV, TrackError, known_tracks, load_track
from services.simulator.view import local_view, overview


def tracks_main(argv: Sequence[str] | None = None) -> int:
    """List the known tracks with their length and whether they are closed.

    :param argv: command-line arguments after ``tracks``
    :return: exit status
    """
    parser = argparse.ArgumentParser(
        prog="trackshift tracks",
        description=f"List the known tracks (built-in, ${TRACK_PATH_ENV}, --track-dir).",
    )
    add_list(parser, "--track-dir", metavar="DIR", help="extra track directories")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    add_log_level(parser)
    args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    setup_logging("tracks", args.log_level)
    rows = []
    for name in known_tracks(args.track_dir):
        try:
            t = load_track(name, args.track_dir)
        except (TrackError, ValueError) as exc:
            print(f"trackshift tracks: {exc}", file=sys.stderr)
            return 1
        rows.append(
            {
                "name": name,
                "length_m": round(t.length, 3),
                "closed": t.closed,
                "width_m": t.width,
                "source": t.source,
            }
        )
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(f"{'name':<12} {'length':>9}  {'closed':<6}  source")
    for r in rows:
        closed = "yes" if r["closed"] else "no"
        print(f"{r['name']:<12} {r['length_m']:>7.2f} m  {closed:<6}  {r['source']}")
    return 0


def preview_main(argv: Sequence[str] | None = None) -> int:
    """Draw a track with the robot at its start pose and the camera footprint to a PNG.

    :param argv: command-line arguments after ``preview``
    :return: exit status
    """
    parser = argparse.ArgumentParser(
        prog="trackshift preview",
        description="Draw a track (overview), the robot at its start pose and a close-up with "
        "the camera footprint, to a PNG file.",
    )
    parser.add_argument("--track", required=True, help="track name or path to a track file")
    parser.add_argument("--out", required=True, help="output PNG file")
    parser.add_argument("--scene", default="default", choices=list(SCENES))
    add_list(parser, "--track-dir", metavar="DIR", help="extra track directories")
    parser.add_argument("--width", type=int, default=1200, help="overview width in pixels")
    add_log_level(parser)
    args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    setup_logging("preview", args.log_level)
    if not args.out.lower().endswith(".png"):
        print("trackshift preview: --out must name a .png file", file=sys.stderr)
        return 2
    if args.width < 400:
        print("trackshift preview: --width must be at least 400", file=sys.stderr)
        return 2
    try:
        track = load_track(args.track, args.track_dir)
    except (TrackError, ValueError) as exc:
        print(f"trackshift preview: {exc}", file=sys.stderr)
        return 2
    floor, scene = floor_for(track), get_scene(args.scene)
    start = (track.start.x, track.start.y, track.start.theta)
    top = overview(floor, scene, start, width=args.width)
    close = local_view(floor, scene, start, size=400, metres_per_pixel=0.0005)
    panel = np.full((close.shape[0], args.width, 3), 255, dtype=np.uint8)
    panel[:, : close.shape[1]] = close
    label = f"{track.name}: {track.length:.2f} m, {'closed' if track.closed else 'open'}"
    cv2.putText(panel, label, (420, 40), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (0, 0, 0), 2)
    cv2.putText(
        panel,
        "close-up at the start: 0.5 mm/px, camera footprint in light blue",
        (420, 80),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.6,
        (0, 0, 0),
        1,
    )
    image = np.vstack([top, panel])
    if not cv2.imwrite(args.out, np.ascontiguousarray(image[..., ::-1])):
        print(f"trackshift preview: could not write {args.out}", file=sys.stderr)
        return 1
    print(f"wrote {args.out}")
    return 0
