"""`trackshift ros2-bridge`'s refusals of bad options: exit 2 and a line that names the culprit,
before any Zenoh session opens."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import pytest

from trackshift.ros2.node import main


@pytest.fixture
def config(tmp_path: Path) -> Path:
    path = tmp_path / "exp.toml"
    path.write_text('[experiment]\nrun_id = "r"\nschedule = [{ track = "straight", steps = 5 }]\n')
    return path


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--robot"], "--robot needs --config"),
        (["--robot", "--config", "{config}", "--image-topic", "camera"], "--image-topic"),
        (["--config", "{config}", "--namespace", "/a-b"], "namespace"),
        (["--config", "{config}", "--node-name", "bad-name"], "node name"),
        (["--config", "{config}", "--domain-id", "300"], "domain id"),
        (["--config", "{config}", "--envs", "a/b"], "--envs"),
        (["--robot", "--config", "{config}", "--line-rgb", "1,2,3"], "go together"),
        (["--robot", "--config", "{config}", "--line-rgb", "1,2", "--floor-rgb", "3,4,5"], "R,G,B"),
        (["--robot", "--config", "{config}", "--line-rgb", "100,100,100",
          "--floor-rgb", "101,101,101"], "too close"),
        (["--robot", "--config", "{config}", "--action-period", "-1"], "action period"),
        (["--config", "{config}", "--discover-timeout", "0"], "--discover-timeout"),
        (["--config", "{config}", "--connect", "tcp/nowhere"], "--connect"),
    ],
)  # fmt: skip
def test_bad_options_exit_2_naming_the_culprit(
    args: list[str], message: str, config: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main([a.replace("{config}", str(config)) for a in args]) == 2
    assert message in capsys.readouterr().err


def test_a_bad_ros_domain_id_in_the_environment_is_refused(
    config: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("ROS_DOMAIN_ID", "zero")
    assert main(["--config", str(config)]) == 2
    assert "ROS_DOMAIN_ID" in capsys.readouterr().err


def test_a_robot_is_one_training_env(config: Path, capsys: pytest.CaptureFixture[str]) -> None:
    config.write_text(
        config.read_text().replace("[experiment]\n", "[experiment]\ntrain_envs = 2\n")
    )
    config.write_text(config.read_text().replace("steps = 5", "steps = 10"))
    assert main(["--robot", "--config", str(config)]) == 2
    assert "a robot is one training env" in capsys.readouterr().err


def _seen(session: Any, key: str, within: float = 30.0) -> bool:
    """Whether ``session`` sees the liveliness token ``key`` (asked until ``within`` s pass)."""
    deadline = time.monotonic() + within
    while time.monotonic() < deadline:
        if any(r.ok is not None for r in session.liveliness().get(key, timeout=1.0)):
            return True
        time.sleep(0.05)
    return False


def test_without_a_run_id_the_one_run_on_the_network_is_found() -> None:
    import logging

    import zenoh

    from services.common.config_file import ConfigError
    from tests.deploy.helpers import free_port
    from tests.ros2.standin import session_config
    from trackshift.ros2.node import discover_run

    ep = f"tcp/127.0.0.1:{free_port()}"
    log = logging.getLogger("test")
    with (
        zenoh.open(session_config(listen=ep)) as services,
        zenoh.open(session_config(connect=ep)) as bridge,
    ):
        with pytest.raises(ConfigError, match="no trackshift run answered"):
            discover_run(bridge, 0.5, log)
        first = services.liveliness().declare_token("trackshift/run-a/alive/simulator")
        try:
            assert discover_run(bridge, 10.0, log) == "run-a"
            second = services.liveliness().declare_token("trackshift/run-b/alive/learner")
            try:
                # a token reaches the other session some time after its declaration
                assert _seen(bridge, "trackshift/run-b/alive/learner")
                with pytest.raises(ConfigError, match=r"several runs.*run-a, run-b"):
                    discover_run(bridge, 10.0, log)
            finally:
                second.undeclare()
        finally:
            first.undeclare()
