"""Make ``docs/figures/recording_web_viewer.png``: a tiny run's recording in Rerun's web viewer.

    PYTHONPATH=. .venv/bin/python docs/figures/make_screenshot.py [--out PNG] [--keep NEW_DIR]

A two-sub-task Q-table run (straight, then zero) in process, its recording served by the web
viewer of the rerun-sdk wheel on 127.0.0.1 with a blueprint that opens on the policy frozen after
sub-task 1 on the zero track (the ``eval_step`` timeline, cursor at the end), and a screenshot by
headless Chromium (Debian's ``chromium`` package: ``apt-get install chromium``; WebGL through
SwiftShader, no GPU or display needed), driven through its DevTools port on loopback: its
``--screenshot`` flag shoots at the page's load event, before the viewer has started.
"""

from __future__ import annotations

import argparse
import base64
import json
import logging
import os
import shutil
import socket
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any
from urllib.parse import quote, urlsplit
from urllib.request import urlopen

from protocol.session import free_tcp_endpoint
from services.common.config_file import check_document
from services.evaluator import blueprint as bp
from services.evaluator.settings import viewer_listening
from trackshift.experiment import resolve_experiment
from trackshift.run.inproc import InProcessRun
from trackshift.tools.rrd import rerun_executable

OUT = Path(__file__).resolve().parent / "recording_web_viewer.png"
WINDOW = "1600,1000"
OPEN_ON = (1, 1)
"""The tab the picture shows: policy tab 1 (after S1 straight), its setting 1 (on S2 zero)."""


def tiny_run(run_dir: Path) -> InProcessRun:
    doc: dict[str, Any] = {
        "experiment": {"run_id": "screenshot", "preset": "qtable", "seed": 1, "eval_steps": 200,
                       "schedule": "here"},
        "schedules": {"here": {"subtasks": [{"track": "straight", "steps": 1500},
                                            {"track": "zero", "steps": 1500}]}},
    }  # fmt: skip
    run = InProcessRun(resolve_experiment(check_document(doc)), run_dir, 10_000,
                       logging.getLogger("screenshot"))  # fmt: skip
    run.run()
    return run


def free_port() -> int:
    return int(free_tcp_endpoint().rsplit(":", 1)[1])


def serve(files: list[Path], log: Path) -> tuple[subprocess.Popen[bytes], str]:
    """The web viewer on loopback serving ``files``; the process and the page's URL."""
    web, grpc = free_port(), free_port()
    cmd = [str(rerun_executable()), "--bind", "127.0.0.1", "--web-viewer", "--renderer", "webgl",
           "--web-viewer-port", str(web), "--port", str(grpc), *map(str, files)]  # fmt: skip
    with log.open("wb") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    grpc_url = f"rerun+http://127.0.0.1:{grpc}/proxy"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        if viewer_listening(grpc_url, 0.5) and viewer_listening(f"http://127.0.0.1:{web}", 0.5):
            return proc, f"http://127.0.0.1:{web}/?url={quote(grpc_url, safe='')}&renderer=webgl"
        time.sleep(0.5)
    proc.terminate()
    raise RuntimeError(f"the web viewer did not start; its output:\n{log.read_text()[-2000:]}")


class _DevTools:
    """The least of the Chrome DevTools protocol over one WebSocket (stdlib only): a command
    sent, its answer read (events in between skipped)."""

    def __init__(self, ws_url: str) -> None:
        parts = urlsplit(ws_url)
        self.sock = socket.create_connection((parts.hostname, parts.port), timeout=120)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall(
            f"GET {parts.path} HTTP/1.1\r\nHost: {parts.netloc}\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
            "Sec-WebSocket-Version: 13\r\n\r\n".encode()
        )
        head = b""
        while b"\r\n\r\n" not in head:
            head += self.sock.recv(1)
        if b" 101 " not in head.split(b"\r\n", 1)[0]:
            raise RuntimeError(f"DevTools refused the WebSocket: {head[:200]!r}")
        self.next_id = 0

    def _exact(self, n: int) -> bytes:
        data = b""
        while len(data) < n:
            chunk = self.sock.recv(n - len(data))
            if not chunk:
                raise RuntimeError("DevTools closed the WebSocket")
            data += chunk
        return data

    def _message(self) -> bytes:
        payload = b""
        while True:
            b0, b1 = self._exact(2)
            n = b1 & 0x7F
            if n == 126:
                n = struct.unpack(">H", self._exact(2))[0]
            elif n == 127:
                n = struct.unpack(">Q", self._exact(8))[0]
            payload += self._exact(n)
            if b0 & 0x80:  # the last fragment
                return payload

    def call(self, method: str, **params: Any) -> dict[str, Any]:
        self.next_id += 1
        data = json.dumps({"id": self.next_id, "method": method, "params": params}).encode()
        mask = os.urandom(4)
        n = len(data)
        size = bytes([0x80 | n]) if n < 126 else b"\xfe" + struct.pack(">H", n)
        masked = bytes(b ^ mask[i % 4] for i, b in enumerate(data))
        self.sock.sendall(b"\x81" + size + mask + masked)
        while True:
            answer: dict[str, Any] = json.loads(self._message())
            if answer.get("id") == self.next_id:
                if "error" in answer:
                    raise RuntimeError(f"DevTools {method}: {answer['error']}")
                return answer.get("result", {})


def screenshot(url: str, out: Path, chromium: str, wait_s: float, profile: Path) -> None:
    """Open ``url`` in headless Chromium, wait ``wait_s`` seconds of real time (the viewer's
    WebAssembly compiles and the recording streams in), then save the page as a PNG."""
    port = free_port()
    cmd = [chromium, "--headless", "--no-sandbox", "--disable-dev-shm-usage",
           "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
           "--ignore-gpu-blocklist", "--hide-scrollbars", f"--window-size={WINDOW}",
           f"--remote-debugging-port={port}", f"--user-data-dir={profile}",
           "about:blank"]  # fmt: skip
    browser = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        pages: list[dict[str, Any]] = []
        while not pages and time.monotonic() < deadline:
            try:
                with urlopen(f"http://127.0.0.1:{port}/json/list", timeout=2) as answer:
                    pages = [p for p in json.load(answer) if p.get("type") == "page"]
            except OSError:
                time.sleep(0.5)
        if not pages:
            raise RuntimeError("headless Chromium did not open its DevTools port")
        tools = _DevTools(pages[0]["webSocketDebuggerUrl"])
        width, height = (int(v) for v in WINDOW.split(","))
        tools.call("Emulation.setDeviceMetricsOverride", width=width, height=height,
                   deviceScaleFactor=1, mobile=False)  # fmt: skip
        tools.call("Page.navigate", url=url)
        time.sleep(wait_s)
        png = tools.call("Page.captureScreenshot", format="png")["data"]
        out.write_bytes(base64.b64decode(png))
    finally:
        browser.terminate()
        browser.wait(timeout=30)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=OUT, help=f"the PNG (default {OUT})")
    parser.add_argument("--keep", type=Path, help="make the run in this new directory, kept")
    parser.add_argument("--chromium", default=shutil.which("chromium") or "/usr/bin/chromium")
    parser.add_argument(
        "--wait", type=float, default=150.0, help="seconds the page gets to load (default 150)"
    )
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = args.keep or Path(tmp) / "run"
        evaluator = tiny_run(run_dir).evaluator
        assert evaluator is not None
        (rrd,) = sorted((run_dir / "recordings").glob("*.rrd"))
        # The run's own layout opened on one evaluation: a blueprint file served with the
        # recording is the one the viewer opens on.
        rbl = Path(tmp) / "screenshot.rbl"
        blueprint = bp.default_blueprint(evaluator.recording_tabs(), open_on=OPEN_ON)
        blueprint.save("trackshift", rbl)
        proc, url = serve([rrd, rbl], Path(tmp) / "viewer.log")
        try:
            args.out.parent.mkdir(parents=True, exist_ok=True)
            screenshot(url, args.out, args.chromium, args.wait, Path(tmp) / "chromium")
        finally:
            proc.terminate()
            proc.wait(timeout=30)
    print(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
