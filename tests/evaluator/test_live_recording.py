"""Live viewing: the recording streamed to a Rerun gRPC endpoint while it is written, and the
options of `trackshift up` and `trackshift evaluator` that ask for it. No viewer is started: a
headless ``rerun --save`` (a gRPC server writing what it receives to a file) stands in for one."""

from __future__ import annotations

import logging
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from protocol.session import free_tcp_endpoint
from services.evaluator import blueprint as bp
from services.evaluator import node
from services.evaluator.recording import RunRecorder
from services.evaluator.settings import viewer_listening
from trackshift.experiment import resolve_experiment
from trackshift.run import up
from trackshift.run.live import viewer_args, with_viewer
from trackshift.tools.rrd import read_contents, rerun_executable


def _port() -> int:
    return int(free_tcp_endpoint().rsplit(":", 1)[1])


@pytest.mark.timeout(120)
def test_the_recording_reaches_a_listening_endpoint_and_its_file(tmp_path: Path) -> None:
    port, received = _port(), tmp_path / "received.rrd"
    cmd = [str(rerun_executable()), "--bind", "127.0.0.1", "--port", str(port),
           "--save", str(received)]  # fmt: skip
    server = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    try:
        for _ in range(200):
            if viewer_listening(url, 0.2):
                break
            time.sleep(0.1)
        with RunRecorder(tmp_path / "run.rrd", "run-live", live_url=url) as rec:
            for step in range(40):
                rec.log_train_frame(step, 0.2 * step, 0.5, np.zeros((5, 100, 3), np.uint8))
    finally:
        server.send_signal(signal.SIGINT)  # it finishes the file it saves on Ctrl-C
        server.wait(timeout=60)
    for path in (tmp_path / "run.rrd", received):
        contents = read_contents(path)
        assert contents.rows[bp.TRAIN_REWARD] == 40
        assert contents.blueprints == 1


@pytest.mark.timeout(60)
def test_nothing_listening_leaves_the_file_whole_and_says_so(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    url = f"rerun+http://127.0.0.1:{_port()}/proxy"  # free: nobody listens
    with (
        caplog.at_level(logging.WARNING),
        RunRecorder(tmp_path / "run.rrd", "r", live_url=url) as rec,
    ):
        rec.log_train_frame(0, 0.0, 0.5, None)
    assert f"no Rerun viewer at {url}" in caplog.text
    assert read_contents(tmp_path / "run.rrd").rows[bp.TRAIN_REWARD] == 1


def test_up_passes_a_viewer_url_to_the_evaluator_only() -> None:
    url = "rerun+http://127.0.0.1:9876/proxy"
    args = up.build_parser().parse_args(["--rerun-connect", url])
    exp = resolve_experiment(up.experiment_document(args))
    live = with_viewer(args, exp)
    assert live.evaluator.rerun_connect == url
    assert viewer_args(live) == ["--rerun-connect", url]
    # Not part of the experiment: the document (config.json, the resume check) is unchanged.
    assert live.document == exp.document
    plain = with_viewer(up.build_parser().parse_args([]), exp)
    assert plain.evaluator.rerun_connect is None and viewer_args(plain) == []


BAD_URLS = ["127.0.0.1:9876", "rerun+http://127.0.0.1/proxy", "rerun+http://127.0.0.1:9876/other",
            "http://x:1/proxy"]  # fmt: skip


@pytest.mark.parametrize("bad", BAD_URLS)
def test_a_bad_viewer_url_is_refused_with_the_option_named(
    bad: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exit_up:
        up.build_parser().parse_args(["--rerun-connect", bad])
    assert exit_up.value.code == 2
    assert "--rerun-connect" in capsys.readouterr().err
    assert node.main(["--run-id", "r", "--rerun-connect", bad]) == 2
    assert "--rerun-connect" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        up.build_parser().parse_args(["--rerun-spawn", "--rerun-connect", "rerun://h:1/proxy"])
