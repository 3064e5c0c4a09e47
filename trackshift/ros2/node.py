"""``trackshift ros2-bridge``: a run's traffic on an rmw_zenoh network, and a robot in a run.

One Zenoh session reaches both sides: trackshift's services (``--connect`` to ``up --listen``'s
endpoint, or to a router) and the ROS 2 graph (``--connect`` to ``rmw_zenohd``, tcp/...:7447).

- **Mirror** (always): each bridged env's new frames, steps, sub-task events and commands are
  published on ROS 2 topics (`trackshift.ros2.mirror`), CDR encoded, each sample with
  rmw_zenoh's attachment, and the bridge's node and its publishers are declared as rmw_zenoh
  liveliness tokens, so ``ros2 node list`` / ``ros2 topic list`` see them.
- **Robot** (``--robot``): the bridge stands in for the simulator: it declares
  ``alive/simulator``, turns the robot's camera images into the training env's frames and the
  learner's commands into Twists on the robot's ``cmd_vel`` (`trackshift.ros2.robot`), refuses
  evaluation envs (a robot is one env), and ends the run with a ``RunDone`` once the schedule is
  over. Run it with the learner alone (no evaluator).

Every callback only queues; the main loop decodes, checks and publishes. Bad payloads are
counted and logged, never fatal.
"""

from __future__ import annotations

import argparse
import logging
import os
import queue
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Final

import zenoh

from protocol.codec import ProtocolError, RejectCounter, encode, try_decode
from protocol.keys import TRAIN_ENV, Keys, check_id, is_valid_id
from protocol.messages import (
    Command,
    EnvControlReply,
    Frame,
    PolicyAnnounce,
    RunDone,
    SubtaskEvent,
)
from protocol.session import publisher
from services.common.config_file import ConfigError
from services.common.options import ListAction, add_list, add_log_level
from services.common.runtime import (
    StopFlag,
    load_service_document,
    run_id_of,
    setup_logging,
    stop_event_on_signals,
)
from services.common.schedule_facts import schedule_facts
from services.simulator.scenes import SCENES, Scene, get_scene, grey_level
from trackshift.ros2.convert import camera_image, twist_of_wheels
from trackshift.ros2.graph import EntityKind, NodeIdentity, attachment, check_name, gid_of
from trackshift.ros2.graph import topic_key as ros_topic_key
from trackshift.ros2.mirror import CHANNELS, DEFAULT_NAMESPACE, Channel, Mirror, env_topic
from trackshift.ros2.robot import Out, RobotLoop, RobotSettings
from trackshift.ros2.types import IMAGE, TWIST, CdrError, deserialize, serialize

DEFAULT_NODE: Final[str] = "trackshift_bridge"
"""The bridge's ROS 2 node name."""
MAX_IMAGE_BYTES: Final[int] = 64 * 1024 * 1024
"""Largest CDR image accepted from a robot."""
DISCOVER_S: Final[float] = 30.0
"""How long the bridge looks for a run on the network when no run id is given (default)."""
DONE_EVERY_S: Final[float] = 1.0
"""How often the robot mode sends its ``RunDone`` until the learner has gone."""
DONE_WAIT_S: Final[float] = 30.0
"""How long it keeps sending it before it gives up on the learner leaving."""
TICK_S: Final[float] = 0.005
"""The main loop's longest wait for a message (the robot loop's clock resolution)."""


@dataclass(frozen=True)
class BridgeSettings:
    """What one bridge does."""

    envs: tuple[str, ...] = (TRAIN_ENV,)
    """The envs whose traffic is mirrored onto ROS 2 topics."""
    domain_id: int = 0
    """The ROS domain id (``ROS_DOMAIN_ID``)."""
    namespace: str = DEFAULT_NAMESPACE
    """Where the mirrored topics go."""
    node_name: str = DEFAULT_NODE
    """The bridge's ROS 2 node name."""
    robot: RobotSettings | None = None
    """Stand in for the simulator with a robot; None: mirror only."""
    image_topic: str = "/camera/image_raw"
    """The robot's camera topic (``sensor_msgs/msg/Image``)."""
    cmd_vel_topic: str = "/cmd_vel"
    """The robot's velocity command topic (``geometry_msgs/msg/Twist``)."""


class RosPublisher:
    """A ROS 2 publisher over Zenoh: the data key, its liveliness token and each sample's
    attachment (sequence number, time, GID)."""

    def __init__(self, session: zenoh.Session, key: str, token: str, typename: str) -> None:
        self.typename = typename
        self.gid = gid_of(token)
        self.sent = 0
        self._pub = session.declare_publisher(
            key,
            congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE,
        )
        self._token = session.liveliness().declare_token(token)

    def put(self, message: object) -> None:
        self.sent += 1
        extra = attachment(self.sent, time.time_ns(), self.gid)
        self._pub.put(serialize(message, self.typename), attachment=extra)

    def close(self) -> None:
        self._token.undeclare()
        self._pub.undeclare()


class RosGraph:
    """The bridge's node on the ROS 2 graph: its token, and its publishers and subscriptions."""

    def __init__(self, session: zenoh.Session, identity: NodeIdentity) -> None:
        self.session = session
        self.identity = identity
        self._next_id = identity.node_id + 1
        self._closers: list[Callable[[], None]] = []
        token = session.liveliness().declare_token(identity.node_token())
        self._closers.append(token.undeclare)

    def _entity(self, kind: EntityKind, topic: str, typename: str) -> tuple[str, str]:
        entity_id, self._next_id = self._next_id, self._next_id + 1
        token = self.identity.entity_token(entity_id, kind, topic, typename)
        return ros_topic_key(self.identity.domain_id, topic, typename), token

    def publisher(self, topic: str, typename: str) -> RosPublisher:
        key, token = self._entity("MP", topic, typename)
        pub = RosPublisher(self.session, key, token, typename)
        self._closers.append(pub.close)
        return pub

    def subscribe(self, topic: str, typename: str, callback: Callable[[zenoh.Sample], None]) -> str:
        """Subscribe to a topic; its data key."""
        key, token = self._entity("MS", topic, typename)
        sub = self.session.declare_subscriber(key, callback)
        live = self.session.liveliness().declare_token(token)
        self._closers += [sub.undeclare, live.undeclare]
        return key

    def close(self) -> None:
        for close in reversed(self._closers):
            close()
        self._closers.clear()


@dataclass
class Bridge:
    """The bridge's main loop over an open session.

    :param session: the one Zenoh session.
    :param keys: the run's keys.
    :param settings: what to bridge.
    :param log: where its lines go.
    """

    session: zenoh.Session
    keys: Keys
    settings: BridgeSettings
    log: logging.Logger
    rejects: RejectCounter = field(default_factory=lambda: RejectCounter("ros2-bridge"))
    inbox: queue.Queue[tuple[str, str, Any]] = field(default_factory=queue.Queue)

    def run(self, stop: StopFlag) -> int:
        """Bridge until the run ends (its ``RunDone``) or ``stop``; the exit status."""
        s, k = self.settings, self.keys
        zid = str(self.session.info.zid())
        identity = NodeIdentity(s.domain_id, zid, s.node_name, node_id=0)
        graph = RosGraph(self.session, identity)
        closers: list[Callable[[], None]] = [graph.close]
        try:
            mirrors = {env: Mirror(env) for env in s.envs}
            ros_pubs = {
                (env, ch): graph.publisher(env_topic(s.namespace, env, ch), typename)
                for env in s.envs
                for ch, typename in CHANNELS.items()
            }
            cmd_envs = set(s.envs) | ({s.robot.env} if s.robot else set())
            for env in sorted(set(s.envs)):
                self._listen(k.frame(env), "frame", env, closers)
                self._listen(k.subtask(env), "subtask", env, closers)
            for env in sorted(cmd_envs):
                self._listen(k.cmd(env), "cmd", env, closers)
            self._listen(k.eval_done(), "done", "", closers)
            robot = self._robot(graph, closers) if s.robot else None
            self.log.info(
                "ros2 bridge up: run %s, ROS domain %d, node /%s, mirroring %s under %s%s",
                k.run_id, s.domain_id, s.node_name, ",".join(s.envs), s.namespace,
                f"; robot on {s.image_topic} -> {s.cmd_vel_topic}" if s.robot else "",
            )  # fmt: skip
            return self._loop(stop, mirrors, ros_pubs, robot)
        finally:
            for close in reversed(closers):
                close()
            self.log.info("ros2 bridge: %d rejected messages %s", self.rejects.total,
                          self.rejects.as_dict())  # fmt: skip

    def _listen(self, key: str, kind: str, env: str, closers: list[Callable[[], None]]) -> None:
        def callback(sample: zenoh.Sample) -> None:
            self.inbox.put((kind, env, sample.payload.to_bytes()))

        sub = self.session.declare_subscriber(key, callback)
        closers.append(sub.undeclare)

    def _robot(self, graph: RosGraph, closers: list[Callable[[], None]]) -> _Robot:
        s, k = self.settings, self.keys
        assert s.robot is not None
        robot = _Robot(
            loop=RobotLoop(s.robot, self._queue_out, self.log),
            frames=publisher(self.session, k.frame(s.robot.env)),
            events=publisher(self.session, k.subtask(s.robot.env)),
            done=publisher(self.session, k.eval_done()),
            cmd_vel=graph.publisher(s.cmd_vel_topic, TWIST),
        )  # fmt: skip
        closers += [robot.frames.undeclare, robot.events.undeclare, robot.done.undeclare]
        graph.subscribe(
            s.image_topic,
            IMAGE,
            lambda sample: self.inbox.put(("image", "", sample.payload.to_bytes())),
        )
        alive = self.session.liveliness().declare_subscriber(
            k.any_alive(),
            lambda sample: self.inbox.put(
                ("alive", str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)
            ),
            history=True,
        )
        announce = self.session.declare_subscriber(
            k.policy_announce(),
            lambda sample: self.inbox.put(("announce", "", sample.payload.to_bytes())),
        )
        closers.append(announce.undeclare)
        control = self.session.declare_queryable(k.control(), self._refuse_control)
        token = self.session.liveliness().declare_token(k.alive("simulator"))
        closers += [alive.undeclare, control.undeclare, token.undeclare]
        return robot

    def _queue_out(self, out: Out) -> None:
        self.inbox.put(("out", "", out))

    def _refuse_control(self, query: zenoh.Query) -> None:
        # A Zenoh thread: encode and reply, nothing that blocks.
        reply = EnvControlReply(
            env=TRAIN_ENV, ok=False,
            error="the ROS 2 bridge drives one robot: no evaluation envs, no replays",
        )  # fmt: skip
        self.rejects.reject(self.keys.control(), "control_refused")
        query.reply(self.keys.control(), encode(reply))

    def _loop(
        self,
        stop: StopFlag,
        mirrors: dict[str, Mirror],
        ros_pubs: dict[tuple[str, Channel], RosPublisher],
        robot: _Robot | None,
    ) -> int:
        while not stop.is_set():
            try:
                kind, env, payload = self.inbox.get(timeout=TICK_S)
            except queue.Empty:
                kind, env, payload = "", "", None
            now = time.monotonic()
            if kind in ("frame", "subtask", "cmd"):
                self._mirror(kind, env, payload, mirrors, ros_pubs, robot, now)
            elif kind == "done":
                done = try_decode(payload, RunDone, self.keys.eval_done(), self.rejects)
                if done is not None and robot is None:
                    self.log.info("the run is over (%s): bridge exits", done.reason)
                    return 0
            elif robot is not None and kind == "image":
                self._image(robot, payload, now)
            elif robot is not None and kind == "alive":
                self._alive(robot, env, payload, now)
            elif robot is not None and kind == "announce":
                ann = try_decode(payload, PolicyAnnounce, self.keys.policy_announce(), self.rejects)
                last = len(robot.loop.settings.subtasks) - 1
                if ann is not None and ann.reason == "subtask_end" and ann.subtask == last:
                    robot.last_policy = True
            elif robot is not None and kind == "out":
                robot.send(payload)
            if robot is not None:
                robot.loop.tick(now)
                if robot.finished(now, self.log):
                    return 0
        return 0

    def _mirror(
        self,
        kind: str,
        env: str,
        payload: bytes,
        mirrors: dict[str, Mirror],
        ros_pubs: dict[tuple[str, Channel], RosPublisher],
        robot: _Robot | None,
        now: float,
    ) -> None:
        k = self.keys
        out: list[tuple[Channel, Any]] = []
        mirror = mirrors.get(env)
        if kind == "frame":
            frame = try_decode(payload, Frame, k.frame(env), self.rejects)
            if frame is not None and frame.env != env:
                self.rejects.reject(k.frame(env), "env_mismatch")
            elif frame is not None and mirror is not None:
                out = list(mirror.on_frame(frame))
        elif kind == "subtask":
            event = try_decode(payload, SubtaskEvent, k.subtask(env), self.rejects)
            if event is not None and event.env == env and mirror is not None:
                out = list(mirror.on_event(event))
        else:
            command = try_decode(payload, Command, k.cmd(env), self.rejects)
            if command is not None and command.env != env:
                self.rejects.reject(k.cmd(env), "env_mismatch")
            elif command is not None:
                if robot is not None and env == robot.loop.settings.env:
                    robot.loop.on_command(command, now)
                if mirror is not None:
                    out = list(mirror.on_command(command))
        for channel, message in out:
            ros_pubs[(env, channel)].put(message)

    def _image(self, robot: _Robot, payload: bytes, now: float) -> None:
        topic = self.settings.image_topic
        try:
            image = camera_image(deserialize(payload, IMAGE, MAX_IMAGE_BYTES))
        except (CdrError, ValueError) as exc:
            self.rejects.reject(topic, "bad_image", str(exc))
            return
        robot.loop.on_image(image, now)

    def _alive(self, robot: _Robot, key: str, present: bool, now: float) -> None:
        try:
            service = self.keys.parse_alive(key)
        except ProtocolError:
            self.rejects.reject(key, "bad_key")
            return
        if service == "learner":
            robot.learner = present
            if present:
                self.log.info("learner present: the schedule starts with the next image")
                robot.loop.start(now)
            else:
                self.log.info("learner gone")


@dataclass
class _Robot:
    """The robot mode's loop and publishers."""

    loop: RobotLoop
    frames: zenoh.Publisher
    events: zenoh.Publisher
    done: zenoh.Publisher
    cmd_vel: RosPublisher
    learner: bool = False
    last_policy: bool = False
    """The learner announced its policy after the last sub-task: it has learned from the
    schedule's last frame, so it believes a ``RunDone``."""
    done_at: float = 0.0
    done_sent: float = 0.0

    def send(self, out: Out) -> None:
        if out[0] == "frame":
            self.frames.put(encode(out[1]))
        elif out[0] == "event":
            self.events.put(encode(out[1]))
        else:
            left, right = out[1]
            self.cmd_vel.put(twist_of_wheels(left, right))

    def finished(self, now: float, log: logging.Logger) -> bool:
        """After the schedule: once the learner has announced its last policy (or
        `DONE_WAIT_S` passed), send ``RunDone`` every second until the learner has gone."""
        if not self.loop.done:
            return False
        if self.done_at == 0.0:
            self.done_at = now
            log.info("schedule done after %d steps: ending the run", self.loop.step)
        if not self.learner and self.done_sent > 0.0:
            return True
        if now - self.done_at >= DONE_WAIT_S:
            log.warning("the learner is still there %g s after RunDone: bridge exits", DONE_WAIT_S)
            return True
        if not self.last_policy and now - self.done_at < DONE_WAIT_S / 2:
            return False
        if now - self.done_sent >= DONE_EVERY_S:
            self.done_sent = now
            self.done.put(encode(RunDone(ok=True, reason="schedule_done", results_path="")))
        return False


# -- the command line ---------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    from protocol.session import add_zenoh_args

    p = argparse.ArgumentParser(
        prog="trackshift ros2-bridge",
        description="Bridge a trackshift run and a ROS 2 graph on one Zenoh network "
        "(rmw_zenoh): the run's frames, steps, sub-task events and commands as ROS 2 topics; "
        "with --robot, a ROS 2 robot's camera and cmd_vel as the training env.",
    )
    p.add_argument("--config", help="experiment file: the run id and, for --robot, the schedule")
    p.add_argument(
        "--run-id",
        default=None,
        help="run id; default the config's, else the one run found on the network",
    )
    p.add_argument(
        "--domain-id",
        type=int,
        default=None,
        help="ROS domain id (default $ROS_DOMAIN_ID, else 0)",
    )
    p.add_argument(
        "--namespace",
        default=DEFAULT_NAMESPACE,
        help=f"namespace of the run's topics (default {DEFAULT_NAMESPACE})",
    )
    p.add_argument(
        "--node-name",
        default=DEFAULT_NODE,
        help=f"the bridge's ROS 2 node name (default {DEFAULT_NODE})",
    )
    add_list(p, "--envs", help="envs whose traffic to publish (default train)", metavar="ENV")
    p.add_argument(
        "--discover-timeout",
        type=float,
        default=DISCOVER_S,
        metavar="SECONDS",
        help=f"how long to look for a run without --run-id (default {DISCOVER_S:g})",
    )
    r = p.add_argument_group("robot (a ROS 2 robot as the training env)")
    r.add_argument("--robot", action="store_true", help="stand in for the simulator with a robot")
    r.add_argument(
        "--image-topic",
        default="/camera/image_raw",
        help="the robot's camera (sensor_msgs/msg/Image)",
    )
    r.add_argument(
        "--cmd-vel-topic",
        default="/cmd_vel",
        help="the robot's velocity commands (geometry_msgs/msg/Twist)",
    )
    r.add_argument(
        "--scene",
        default="default",
        choices=sorted(SCENES),
        help="the line's look, for finding it in the image (default: dark on light)",
    )
    r.add_argument(
        "--line-rgb",
        default=None,
        metavar="R,G,B",
        help="the line's colour as the camera sees it (with --floor-rgb; replaces --scene)",
    )
    r.add_argument("--floor-rgb", default=None, metavar="R,G,B", help="the floor's colour")
    r.add_argument(
        "--action-period",
        type=float,
        default=0.2,
        metavar="SECONDS",
        help="how long each command is held (default 0.2: the study's 5 Hz)",
    )
    r.add_argument(
        "--resend-after",
        type=float,
        default=0.5,
        metavar="SECONDS",
        help="re-send an unanswered frame after this long (default 0.5)",
    )
    r.add_argument(
        "--episode-steps",
        type=int,
        default=0,
        help="cut an episode after this many steps (default 0: no limit)",
    )
    r.add_argument(
        "--reset-wait",
        type=float,
        default=0.0,
        metavar="SECONDS",
        help="wait after an episode's end for the robot's reset (default 0)",
    )
    add_log_level(p)
    add_zenoh_args(p, ListAction)
    return p


def _rgb(text: str, flag: str) -> tuple[int, int, int]:
    try:
        values = tuple(int(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3 or not all(0 <= v <= 255 for v in values):
        raise ConfigError(f"{flag}: expected R,G,B with each in 0..255, got {text!r}")
    return values[0], values[1], values[2]


def scene_of(args: argparse.Namespace) -> Scene:
    """``--scene``, or the scene ``--line-rgb`` and ``--floor-rgb`` describe."""
    if (args.line_rgb is None) != (args.floor_rgb is None):
        raise ConfigError("--line-rgb and --floor-rgb go together")
    if args.line_rgb is None:
        return get_scene(args.scene)
    line, floor = _rgb(args.line_rgb, "--line-rgb"), _rgb(args.floor_rgb, "--floor-rgb")
    lg, fg = grey_level(line), grey_level(floor)
    if abs(lg - fg) < 10:
        raise ConfigError(f"--line-rgb and --floor-rgb: grey levels {lg:.0f} and {fg:.0f} are "
                          "too close to tell the line from the floor")  # fmt: skip
    return Scene("custom", line, floor, "dark_line" if lg < fg else "light_line", (lg + fg) / 2)


def settings_of(args: argparse.Namespace, doc: dict[str, Any]) -> BridgeSettings:
    """The bridge's settings from its flags and the experiment document; `ConfigError` or
    `ValueError` naming the bad one."""
    domain = args.domain_id
    if domain is None:
        text = os.environ.get("ROS_DOMAIN_ID", "0") or "0"
        if not text.isdigit():
            raise ConfigError(f"ROS_DOMAIN_ID: expected an integer, got {text!r}")
        domain = int(text)
    envs = tuple(check_id(e, "--envs") for e in (args.envs or [TRAIN_ENV]))
    robot = None
    if args.robot:
        facts = schedule_facts(doc)
        if facts.train_envs != 1:
            raise ConfigError("--robot: a robot is one training env; [experiment].train_envs "
                              f"is {facts.train_envs}")  # fmt: skip
        robot = RobotSettings(
            subtasks=facts.subtasks, scene=scene_of(args), action_period=args.action_period,
            resend_after=args.resend_after, episode_steps=args.episode_steps,
            reset_wait=args.reset_wait,
        )  # fmt: skip
    settings = BridgeSettings(
        envs=envs, domain_id=domain, namespace=args.namespace, node_name=args.node_name,
        robot=robot, image_topic=check_name(args.image_topic, "--image-topic"),
        cmd_vel_topic=check_name(args.cmd_vel_topic, "--cmd-vel-topic"),
    )  # fmt: skip
    NodeIdentity(settings.domain_id, "0", settings.node_name)  # checks domain id and node name
    for env in envs:
        env_topic(settings.namespace, env, "image")  # checks the namespace
    return settings


def discover_run(session: zenoh.Session, timeout: float, log: logging.Logger) -> str:
    """The run id of the one run whose services' tokens answer within ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while True:
        runs = set()
        for reply in session.liveliness().get("trackshift/*/alive/*", timeout=1.0):
            if reply.ok is not None:
                parts = str(reply.ok.key_expr).split("/")
                if len(parts) == 4 and is_valid_id(parts[1]):
                    runs.add(parts[1])
        if len(runs) == 1:
            run = runs.pop()
            log.info("found run %s on the network", run)
            return run
        if len(runs) > 1:
            raise ConfigError(f"several runs on the network ({', '.join(sorted(runs))}): "
                              "choose one with --run-id")  # fmt: skip
        if time.monotonic() >= deadline:
            raise ConfigError(f"no trackshift run answered within {timeout:g} s: pass --run-id "
                              "or --config, or check --connect")  # fmt: skip
        time.sleep(0.2)


def main(argv: Sequence[str] | None = None) -> int:
    """``trackshift ros2-bridge``."""
    from protocol.session import SessionOpenError, open_session, zenoh_config

    args = build_parser().parse_args(None if argv is None else list(argv))
    log = setup_logging("ros2-bridge", args.log_level)
    try:
        if args.robot and not args.config:
            raise ConfigError("--robot needs --config: the experiment file the learner runs")
        doc = load_service_document(args)
        settings = settings_of(args, doc)
        run_id = doc.get("experiment", {}).get("run_id") or None
        if args.robot:
            run_id = run_id_of(doc)
        if not 0 < args.discover_timeout <= 3600:
            raise ConfigError("--discover-timeout: seconds in (0, 3600]")
        config = zenoh_config(
            mode=args.mode, connect=args.connect, listen=args.listen, config_file=args.zenoh_config
        )
    except ValueError as exc:  # ConfigError is one
        print(f"trackshift ros2-bridge: {exc}", file=sys.stderr)
        return 2
    stop = stop_event_on_signals()
    try:
        with open_session(config) as session:
            try:
                run = run_id or discover_run(session, args.discover_timeout, log)
            except ConfigError as exc:
                print(f"trackshift ros2-bridge: {exc}", file=sys.stderr)
                return 2
            bridge = Bridge(session, Keys(run), settings, log)
            return bridge.run(stop)
    except (SessionOpenError, zenoh.ZError) as exc:
        print(f"trackshift ros2-bridge: no Zenoh session: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
