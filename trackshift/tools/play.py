"""``trackshift play``: run a trained policy greedily in the gymnasium env and watch it.

It prints the reward of every step and each episode's return; ``--video`` writes the env's
top-down view (``render_mode="rgb_array"``) with the camera frame below it to an mp4 (OpenCV's
VideoWriter), ``--rerun`` the camera frames, the robot's path on the track, the reward, the action
and the deviation to a Rerun ``.rrd`` file (opened with ``rerun FILE``; no viewer is started).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from services.common.options import add_list, add_log_level
from services.common.runtime import setup_logging
from services.simulator.scenes import SCENES
from services.simulator.tracks import TrackError, load_track

if TYPE_CHECKING:
    import rerun as rr

    from services.simulator.env import LineFollowerEnv
    from trackshift.policy import Policy

PROG = "trackshift play"
CAMERA_ZOOM = 4
"""Pixels per camera pixel in the video's camera strip (100 x 5 -> 400 x 20)."""
CAPTION_HEIGHT = 24
"""Pixels of the video's caption bar (episode, step, action, reward)."""


@dataclass(frozen=True)
class StepRecord:
    """One step of a played episode."""

    episode: int
    """Episode number, from 1."""
    step: int
    """Step in the episode, from 1."""
    action: int
    """The policy's action, 0..8 (the paper's action ``action + 1``)."""
    reward: float
    """The step's reward."""
    deviation: float | None
    """Normalised deviation (d - 50) / 50 of the new frame, or None (line lost)."""
    terminated: bool
    """The line was lost."""
    truncated: bool
    """The end of an open track or the step limit was reached."""


def play_episode(
    env: LineFollowerEnv, policy: Policy, episode: int, seed: int | None, sink: _Sinks
) -> list[StepRecord]:
    """Run one greedy episode to its end; every step goes to ``sink`` as it happens.

    :param env: the env (``render_mode="rgb_array"`` when a video is written).
    :param policy: the policy.
    :param episode: the episode's number, from 1.
    :param seed: the reset's seed (None: the env's generator goes on).
    :param sink: where each step goes.
    """
    obs, info = env.reset(seed=seed)
    policy.reset()
    sink.frame(env, obs, info, episode, None)
    records: list[StepRecord] = []
    while True:
        action = policy.act(obs)
        obs, reward, terminated, truncated, info = env.step(action)
        rec = StepRecord(episode, len(records) + 1, action, float(reward),
                         info["normalised_deviation"], terminated, truncated)  # fmt: skip
        records.append(rec)
        sink.frame(env, obs, info, episode, rec)
        if terminated or truncated:
            return records


class _Sinks:
    """The printed lines, the video and the Rerun recording of the steps played."""

    def __init__(self, quiet: bool, video: _Video | None, recording: _Recording | None) -> None:
        self.quiet = quiet
        self.video = video
        self.recording = recording
        self.total_steps = 0

    def frame(
        self,
        env: LineFollowerEnv,
        obs: NDArray[np.uint8],
        info: dict[str, Any],
        episode: int,
        rec: StepRecord | None,
    ) -> None:
        """One frame: a reset's (``rec`` None) or a step's."""
        if rec is not None:
            self.total_steps += 1
            if not self.quiet:
                d = "lost" if rec.deviation is None else f"{rec.deviation:+.3f}"
                print(f"episode {rec.episode} step {rec.step}: action {rec.action + 1} "
                      f"reward {rec.reward:+.4f} deviation {d}")  # fmt: skip
        if self.video is not None:
            self.video.write(env, obs, rec)
        if self.recording is not None:
            self.recording.log(self.total_steps, episode, obs, info, rec)


class _Video:
    """An mp4 of the top-down view, the camera frame and a caption, at the env's 5 Hz."""

    def __init__(self, path: Path) -> None:
        import cv2

        self.path = path
        self.cv2 = cv2
        self.writer: Any = None

    def write(self, env: LineFollowerEnv, obs: NDArray[np.uint8], rec: StepRecord | None) -> None:
        cv2 = self.cv2
        view = env.render()
        assert view is not None  # the env is made with render_mode="rgb_array"
        width = view.shape[1]
        camera = np.repeat(np.repeat(obs, CAMERA_ZOOM, axis=0), CAMERA_ZOOM, axis=1)
        strip = np.full((camera.shape[0], width, 3), 255, np.uint8)
        strip[:, : min(width, camera.shape[1])] = camera[:, :width]
        caption = np.full((CAPTION_HEIGHT, width, 3), 255, np.uint8)
        text = "reset" if rec is None else (
            f"ep {rec.episode} step {rec.step} action {rec.action + 1} reward {rec.reward:+.3f}"
        )  # fmt: skip
        cv2.putText(caption, text, (6, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1)
        frame = np.ascontiguousarray(np.vstack([view, strip, caption])[..., ::-1])  # RGB -> BGR
        if self.writer is None:
            fourcc = cv2.VideoWriter.fourcc(*"mp4v")
            fps = float(env.metadata["render_fps"])
            size = (frame.shape[1], frame.shape[0])
            self.writer = cv2.VideoWriter(str(self.path), fourcc, fps, size)
            if not self.writer.isOpened():
                raise OSError(f"--video: OpenCV cannot write an mp4 to {self.path}")
        self.writer.write(frame)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.release()


class _Recording:
    """A Rerun recording of the steps: timelines ``step`` (over all episodes) and ``episode``."""

    def __init__(self, path: Path, env: LineFollowerEnv, policy: Policy) -> None:
        import rerun as rr

        from services.evaluator.recording import topdown, topdown_strip

        self.rr = rr
        self.topdown = topdown
        self.stream: rr.RecordingStream = rr.RecordingStream("trackshift-play")
        self.stream.save(path)
        self.path = path
        strip = topdown_strip(env.track.points)  # y up, as the run's recordings show it
        self.stream.log("topdown/track", rr.LineStrips2D([strip], radii=0.0125), static=True)
        self.stream.log("policy", rr.TextDocument(f"{policy!r} on {env.track.name}"), static=True)

    def log(
        self,
        step: int,
        episode: int,
        obs: NDArray[np.uint8],
        info: dict[str, Any],
        rec: StepRecord | None,
    ) -> None:
        rr, s = self.rr, self.stream
        s.set_time("step", sequence=step)
        s.set_time("episode", sequence=episode)
        if rec is not None:
            s.log("reward", rr.Scalars(rec.reward))
            s.log("action", rr.Scalars(rec.action + 1))  # the paper's 1..9
            if rec.deviation is not None:
                s.log("deviation", rr.Scalars(rec.deviation))
        s.log("camera", rr.Image(obs))
        x, y, _ = info["pose"]
        s.log("topdown/robot", rr.Points2D([self.topdown(x, y)], radii=0.05))

    def close(self) -> None:
        self.stream.flush()
        self.stream.disconnect()


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=PROG,
        description="Run a trained policy greedily (epsilon = 0) in the gymnasium env "
        "trackshift/LineFollower-v0 and print the reward of every step.",
    )
    p.add_argument("run_dir", metavar="RUN_DIR", help="a run directory, or a snapshot .snap file")
    p.add_argument("--track", required=True, help="track name or path to a track file")
    add_list(p, "--track-dir", metavar="DIR", help="extra track directories")
    p.add_argument("--scene", default="default", help=f"one of {', '.join(SCENES)}")
    p.add_argument("--episodes", type=int, default=1, help="episodes to play (default 1)")
    p.add_argument(
        "--steps",
        type=int,
        default=None,
        help="at most this many steps an episode (default: the track's step limit, docs/WORLD.md)",
    )
    p.add_argument(
        "--version", type=int, default=None, help="policy version (default: the run's last)"
    )
    p.add_argument("--seed", type=int, default=1, help="seed of the first reset and of tie-breaks")
    p.add_argument("--video", type=Path, default=None, help="write an mp4 of the top-down view")
    p.add_argument(
        "--rerun",
        nargs="?",
        type=Path,
        const=Path(),
        default=None,
        metavar="RRD",
        help="write a Rerun recording (default: next to --video, else play.rrd here)",
    )
    p.add_argument("--quiet", action="store_true", help="print only each episode's return")
    add_log_level(p)
    return p


def _fail(message: str) -> int:
    print(f"{PROG}: {message}", file=sys.stderr)
    return 2


def main(argv: Sequence[str] | None = None) -> int:
    """``trackshift play``.

    :param argv: the arguments after ``play``.
    :returns: 0 done, 1 an output file cannot be written, 2 bad input.
    """
    args = _parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    setup_logging("play", args.log_level)
    if args.scene not in SCENES:
        return _fail(f"--scene: unknown scene {args.scene!r}; known scenes: {', '.join(SCENES)}")
    if args.episodes < 1:
        return _fail(f"--episodes: must be >= 1, got {args.episodes}")
    if args.steps is not None and args.steps < 1:
        return _fail(f"--steps: must be >= 1, got {args.steps}")
    if args.video is not None and args.video.suffix.lower() != ".mp4":
        return _fail(f"--video: must name an .mp4 file, got {args.video}")
    rrd = args.rerun
    if rrd == Path():
        rrd = args.video.with_suffix(".rrd") if args.video is not None else Path("play.rrd")
    if rrd is not None and rrd.suffix != ".rrd":
        return _fail(f"--rerun: must name an .rrd file, got {rrd}")
    try:
        track = load_track(args.track, args.track_dir)
    except (TrackError, ValueError) as exc:  # an unknown name lists the known ones
        return _fail(f"--track: {exc}")

    from services.simulator.env import LineFollowerEnv
    from trackshift.policy import PolicyLoadError, load_policy

    try:
        policy = load_policy(args.run_dir, args.version, scene=args.scene, seed=args.seed)
    except PolicyLoadError as exc:
        return _fail(str(exc))
    env = LineFollowerEnv(
        track,
        overrides={"scene": args.scene},
        render_mode="rgb_array" if args.video is not None else None,
        step_limit=args.steps,
    )
    print(f"{PROG}: policy v{policy.version} ({policy.kind}, step {policy.step}) from "
          f"{policy.path} on {track.name}, scene {args.scene}, at most {env.step_limit} steps "
          "an episode")  # fmt: skip
    video = recording = None
    try:
        for out in (args.video, rrd):
            if out is not None:
                out.parent.mkdir(parents=True, exist_ok=True)
        video = _Video(args.video) if args.video is not None else None
        recording = _Recording(rrd, env, policy) if rrd is not None else None
        sinks = _Sinks(args.quiet, video, recording)
        returns = []
        for episode in range(1, args.episodes + 1):
            seed = args.seed if episode == 1 else None
            records = play_episode(env, policy, episode, seed, sinks)
            total = sum(r.reward for r in records)
            returns.append(total)
            end = records[-1]
            why = "line lost" if end.terminated else (
                "step limit" if end.step == env.step_limit else "end of the track"
            )  # fmt: skip
            print(f"episode {episode}: {len(records)} steps, return {total:.4f} ({why})")
    except OSError as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 1
    finally:
        if video is not None:
            video.close()
        if recording is not None:
            recording.close()
        env.close()
    if len(returns) > 1:
        print(f"mean return over {len(returns)} episodes: {float(np.mean(returns)):.4f}")
    for label, out in (("video", args.video), ("recording", rrd)):
        if out is not None:
            print(f"wrote {label} {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
