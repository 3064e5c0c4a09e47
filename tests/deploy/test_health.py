"""``trackshift health ROLE``, the compose healthcheck: up while the role's liveliness token is
declared on the network it is pointed at, not up otherwise, bad options refused."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from protocol.keys import Keys
from protocol.session import free_tcp_endpoint, open_session, zenoh_config
from tests.common.helpers import CONFIG, kill, wait_for_line
from trackshift.tools.health import main

pytestmark = pytest.mark.timeout(60)

REPO = Path(__file__).resolve().parents[2]
RUN = "health-run"


@pytest.fixture
def peer() -> Iterator[tuple[zenoh.Session, str]]:
    """A Zenoh peer listening on a free loopback port, and that endpoint."""
    endpoint = free_tcp_endpoint()
    with open_session(zenoh_config(listen=[endpoint])) as session:
        yield session, endpoint


def test_up_while_the_token_is_declared(
    peer: tuple[zenoh.Session, str], capsys: pytest.CaptureFixture[str]
) -> None:
    session, endpoint = peer
    token = session.liveliness().declare_token(Keys(RUN).alive("learner"))
    try:
        assert main(["learner", "--run-id", RUN, "--connect", endpoint, "--timeout", "10"]) == 0
        assert capsys.readouterr().out == "learner: up\n"
        # another role, or the same role of another run, is not up
        assert main(["evaluator", "--run-id", RUN, "--connect", endpoint, "--timeout", "1"]) == 1
        assert "no token trackshift/health-run/alive/evaluator" in capsys.readouterr().err
        assert main(["learner", "--run-id", "other", "--connect", endpoint, "--timeout", "1"]) == 1
    finally:
        token.undeclare()
    assert main(["learner", "--run-id", RUN, "--connect", endpoint, "--timeout", "1"]) == 1


def test_the_run_id_comes_from_the_config_file(
    peer: tuple[zenoh.Session, str], tmp_path: Path
) -> None:
    session, endpoint = peer
    config = tmp_path / "exp.toml"
    config.write_text(f'[experiment]\nrun_id = "{RUN}"\n')
    token = session.liveliness().declare_token(Keys(RUN).alive("simulator"))
    try:
        argv = ["simulator", "--config", str(config), "--connect", endpoint, "--timeout", "10"]
        assert main(argv) == 0
    finally:
        token.undeclare()


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["learner"], "[experiment].run_id: a run id is needed"),
        (["no/such", "--run-id", RUN], "invalid role 'no/such'"),
        (["learner", "--run-id", RUN, "--timeout", "0"], "--timeout: seconds in (0, 3600]"),
        (["learner", "--run-id", RUN, "--connect", "tcp/localhost"], "--connect 'tcp/localhost'"),
    ],
)
def test_bad_options_exit_2(
    argv: list[str], expected: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(argv) == 2
    assert capsys.readouterr().err.startswith(f"trackshift health: {expected}")


@pytest.mark.slow
def test_as_a_process_with_a_token_and_without(peer: tuple[zenoh.Session, str]) -> None:
    session, endpoint = peer
    argv = [sys.executable, "-m", "trackshift", "health", "evaluator", "--run-id", RUN]
    argv += ["--connect", endpoint, "--timeout", "10"]
    token = session.liveliness().declare_token(Keys(RUN).alive("evaluator"))
    try:
        up = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=45)
    finally:
        token.undeclare()
    assert up.returncode == 0, up.stderr
    argv[-1] = "1"
    down = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=45)
    assert down.returncode == 1, down.stderr


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_a_real_learner_is_up_until_it_stops(tmp_path: Path) -> None:
    endpoint = free_tcp_endpoint()
    config = tmp_path / "exp.toml"
    config.write_text(CONFIG)  # run id lock-test
    log = tmp_path / "learner.log"
    argv = [sys.executable, "-m", "trackshift", "learner", "--config", str(config)]
    argv += ["--run-dir", str(tmp_path / "run"), "--listen", endpoint]
    with open(log, "wb") as out:
        proc = subprocess.Popen(argv, cwd=REPO, stdout=out, stderr=subprocess.STDOUT)
    try:
        wait_for_line(proc, log, "learner up", 90)
        check = ["--config", str(config), "--connect", endpoint, "--timeout", "10"]
        assert main(["learner", *check]) == 0
        assert main(["simulator", *check[:-1], "1"]) == 1  # not started
        proc.terminate()
        assert proc.wait(30) == 0
        assert main(["learner", *check[:-1], "1"]) == 1
    finally:
        kill(proc)
