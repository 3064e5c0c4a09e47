"""The bridge between real processes: a stand-in ROS 2 robot (zenoh and rosbags only, on
rmw_zenoh's keys) trained by trackshift's learner, and a stand-in ROS 2 subscriber watching a
run of `trackshift up`."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from protocol.actions import ACTIONS
from tests.deploy.helpers import free_port
from tests.ros2.standin import (
    JAZZY_HASHES,
    STORE,
    StandInRobot,
    attachment,
    session_config,
)

pytestmark = pytest.mark.timeout(240)
REPO = Path(__file__).resolve().parents[2]
HASH_RE = r"RIHS01_[0-9a-f]{64}"


def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@contextmanager
def cli(args: list[str], log: Path) -> Iterator[subprocess.Popen[bytes]]:
    """``trackshift ARGS`` with its output in ``log``; killed if still running at the end."""
    with log.open("wb") as out:
        proc = subprocess.Popen(
            [sys.executable, "-m", "trackshift", *args],
            cwd=REPO,
            stdout=out,
            stderr=out,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        try:
            yield proc
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.wait(timeout=30)


class Tokens:
    """Every rmw_zenoh liveliness token of domain 0 seen on the session."""

    def __init__(self, session: zenoh.Session) -> None:
        self.seen: set[str] = set()
        self._sub = session.liveliness().declare_subscriber(
            "@ros2_lv/0/**", lambda s: self.seen.add(str(s.key_expr)), history=True
        )

    def matching(self, pattern: str) -> list[str]:
        return [t for t in self.seen if re.fullmatch(pattern, t)]

    def close(self) -> None:
        self._sub.undeclare()


def test_a_ros2_robot_is_trained_by_the_learner_through_the_bridge(tmp_path: Path) -> None:
    ros, bridge_ep = endpoint(), endpoint()
    steps = 150
    config = tmp_path / "robot.toml"
    config.write_text(
        '[experiment]\nrun_id = "ros2-robot"\npreset = "qtable"\nseed = 1\n'
        f'schedule = [{{ track = "straight", steps = {steps} }}, '
        f'{{ track = "straight", steps = {steps} }}]\n'
    )
    with zenoh.open(session_config(listen=ros)) as session:
        tokens = Tokens(session)
        try:
            with StandInRobot(session) as robot:
                bridge_args = [
                    "ros2-bridge",
                    "--robot",
                    "--config",
                    str(config),
                    "--listen",
                    bridge_ep,
                    "--connect",
                    ros,
                    "--action-period",
                    "0.02",
                ]
                with cli(bridge_args, tmp_path / "bridge.log") as bridge:
                    wait_for(
                        lambda: tokens.matching(r".*/MP/%/%/trackshift_bridge/%cmd_vel/.*"),
                        bridge,
                        tmp_path / "bridge.log",
                    )
                    # A payload that is not an Image: counted and dropped, the bridge goes on.
                    session.put(robot_image_key(), b"not cdr", attachment=attachment(1))
                    learner_args = [
                        "learner",
                        "--config",
                        str(config),
                        "--connect",
                        bridge_ep,
                        "--run-dir",
                        str(tmp_path / "run"),
                    ]
                    with cli(learner_args, tmp_path / "learner.log") as learner:
                        assert bridge.wait(timeout=180) == 0, (tmp_path / "bridge.log").read_text()
                        assert learner.wait(timeout=60) == 0, (tmp_path / "learner.log").read_text()
        finally:
            tokens.close()
    stats = json.loads((tmp_path / "run" / "stats" / "learner.json").read_text())
    assert stats["steps"] == 2 * steps and stats["rejected"] == {}
    # Every command reached the robot as one of the study's actions (or the stop between
    # episodes), in ROS 2's Twist convention.
    allowed = {(round((lw + rw) / 2, 9), round((rw - lw) / 0.09, 9)) for lw, rw in ACTIONS}
    got = {(round(v, 9), round(w, 9)) for v, w in robot.twists}
    assert len(robot.twists) >= 2 * steps and got <= allowed and robot.bad_twists == 0
    assert len(got) > 1  # an epsilon-greedy learner tries several actions
    log = (tmp_path / "bridge.log").read_text()
    assert "bad_image" in log and "schedule done after 300 steps" in log
    # The graph a ROS 2 tool builds from the tokens: the node, its subscription and publishers.
    node = r"@ros2_lv/0/[0-9a-f]{1,32}/0/0/NN/%/%/trackshift_bridge"
    assert len(tokens.matching(node)) == 1
    image = JAZZY_HASHES["sensor_msgs/msg/Image"]
    sub = (
        r"@ros2_lv/0/[0-9a-f]+/0/\d+/MS/%/%/trackshift_bridge/%camera%image_raw/"
        rf"sensor_msgs::msg::dds_::Image_/{image}/::,10:,:,:,,"
    )
    assert len(tokens.matching(sub)) == 1
    assert tokens.matching(
        r".*/MP/%/%/trackshift_bridge/%trackshift%train%step/"
        rf"trackshift_msgs::msg::dds_::Step_/{HASH_RE}/::,10:,:,:,,"
    )


def robot_image_key() -> str:
    return (
        f"0/camera/image_raw/sensor_msgs::msg::dds_::Image_/{JAZZY_HASHES['sensor_msgs/msg/Image']}"
    )


def wait_for(found: Any, proc: subprocess.Popen[bytes], log: Path, timeout: float = 60) -> None:
    deadline = time.monotonic() + timeout
    while not found():
        assert proc.poll() is None, f"exited {proc.returncode}: {log.read_text()}"
        assert time.monotonic() < deadline, f"not seen in {timeout} s: {log.read_text()}"
        time.sleep(0.05)


class Watcher:
    """A ROS 2 subscriber of the run's topics, decoding with rosbags alone."""

    def __init__(self, session: zenoh.Session) -> None:
        self.images: list[Any] = []
        self.steps: list[Any] = []
        self.twists: list[Any] = []
        self.subtask_payloads: list[bytes] = []
        self.attachments: list[bytes] = []
        self._lock = threading.Lock()
        base = "0/trackshift/train"
        self._subs = [
            session.declare_subscriber(
                f"{base}/image/sensor_msgs::msg::dds_::Image_/{JAZZY_HASHES['sensor_msgs/msg/Image']}",
                lambda s: self._add(
                    self.images,
                    STORE.deserialize_cdr(s.payload.to_bytes(), "sensor_msgs/msg/Image"),
                    s,
                ),
            ),
            session.declare_subscriber(
                f"{base}/cmd_vel/geometry_msgs::msg::dds_::Twist_/{JAZZY_HASHES['geometry_msgs/msg/Twist']}",
                lambda s: self._add(
                    self.twists,
                    STORE.deserialize_cdr(s.payload.to_bytes(), "geometry_msgs/msg/Twist"),
                    s,
                ),
            ),
            session.declare_subscriber(
                f"{base}/step/trackshift_msgs::msg::dds_::Step_/*",
                lambda s: self._add(self.steps, s.payload.to_bytes(), s),
            ),
            session.declare_subscriber(
                f"{base}/subtask/trackshift_msgs::msg::dds_::SubtaskEvent_/*",
                lambda s: self._add(self.subtask_payloads, s.payload.to_bytes(), s),
            ),
        ]

    def _add(self, into: list[Any], item: Any, sample: zenoh.Sample) -> None:
        with self._lock:
            into.append(item)
            if sample.attachment is not None:
                self.attachments.append(sample.attachment.to_bytes())

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()


def test_a_ros2_subscriber_receives_and_decodes_a_runs_images(tmp_path: Path) -> None:
    ros, sim = endpoint(), endpoint()
    run_id = "ros2-mirror"
    with zenoh.open(session_config(listen=ros)) as session:
        watcher = Watcher(session)
        tokens = Tokens(session)
        try:
            bridge_args = ["ros2-bridge", "--run-id", run_id, "--connect", ros, "--connect", sim]
            with cli(bridge_args, tmp_path / "bridge.log") as bridge:
                wait_for(
                    lambda: tokens.matching(
                        r".*/MP/%/%/trackshift_bridge/%trackshift%train%image/.*"
                    ),
                    bridge,
                    tmp_path / "bridge.log",
                )
                up_args = [
                    "up",
                    "--preset",
                    "qtable",
                    "--train-steps",
                    "300",
                    "--eval-steps",
                    "50",
                    "--seed",
                    "1",
                    "--run-id",
                    run_id,
                    "--listen",
                    sim,
                    "--out",
                    str(tmp_path / "run"),
                    "--quiet",
                ]
                with cli(up_args, tmp_path / "up.log") as up:
                    assert up.wait(timeout=180) == 0, (tmp_path / "up.log").read_text()
                    assert bridge.wait(timeout=60) == 0, (tmp_path / "bridge.log").read_text()
        finally:
            watcher.close()
            tokens.close()
    assert watcher.images, (tmp_path / "bridge.log").read_text()
    for img in watcher.images:
        assert (img.height, img.width, img.encoding, img.step) == (5, 100, "rgb8", 300)
        pixels = np.asarray(img.data).reshape(5, 100, 3)
        assert pixels.dtype == np.uint8
    # The line is in view in most frames: dark columns on the light default floor.
    dark = [
        int((np.asarray(i.data).reshape(5, 100, 3).mean(axis=(0, 2)) < 100).sum())
        for i in watcher.images
    ]
    assert np.median(dark) > 5
    # Each new frame once, in order (the lockstep loop's re-sends are not published again).
    from trackshift.ros2.types import STEP, SUBTASK_EVENT, deserialize

    steps = [deserialize(p, STEP, 4096) for p in watcher.steps]
    seqs = [s.seq for s in steps]
    assert seqs == sorted(set(seqs)) and len(seqs) == len(watcher.images)
    assert {s.env for s in steps} == {"train"} and steps[-1].step == 900
    events = [deserialize(p, SUBTASK_EVENT, 65536) for p in watcher.subtask_payloads]
    assert [(e.kind, e.index) for e in events][-2:] == [("end", 2), ("schedule_done", 2)]
    assert len(watcher.twists) >= 900
    assert all(len(a) == 33 and a[16] == 16 for a in watcher.attachments)
