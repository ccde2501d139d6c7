"""`python -m app arm` over Robot Web Services, against the test's own stand-in for an IRC5's RWS 1.0.

The stand-in is a real HTTP server on 127.0.0.1 answering the RobotWare 6 routes abb-robot-client calls
(`rw/panel/ctrlstate`, `rw/panel/opmode`, `rw/rapid/execution`, `rw/rapid/tasks`, the RAPID symbol
`T_ROB1/FootStationEGM/fs_keep_running`) with the JSON shapes of RWS 1.0, and keeping a controller's state
between them: motors go on only in automatic mode, RAPID runs only with the motors on. The command runs as a
lab runs it (a subprocess), through the library's own HTTP client. Nothing here has met a real IRC5.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import urllib.parse
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]
SYMBOL = "/rw/rapid/symbol/data/RAPID/T_ROB1/FootStationEGM/fs_keep_running"


class Irc5Rws:
    """The controller behind the stand-in: what the routes read and change."""

    def __init__(self, opmode: str = "AUTO") -> None:
        self.ctrlstate = "motoroff"
        self.opmode = opmode
        self.execution = "stopped"
        self.keep_running = "TRUE"
        self.resetpp = 0
        self.calls: list[str] = []


def _handler(ctl: Irc5Rws) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        def log_message(self, *args: object) -> None:
            pass

        def _json(self, state: list[dict], code: int = 200) -> None:
            body = json.dumps({"_embedded": {"_state": state}}).encode()
            self.send_response(code)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def _error(self, code: int, msg: str) -> None:
            body = json.dumps({"_embedded": {"status": {"code": -1073445859, "msg": msg}}}).encode()
            self.send_response(code)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def _done(self) -> None:
            self.send_response(204)
            self.end_headers()

        def do_GET(self) -> None:
            path = urllib.parse.urlparse(self.path).path
            ctl.calls.append(f"GET {path}")
            if path == "/rw/panel/ctrlstate":
                self._json([{"ctrlstate": ctl.ctrlstate}])
            elif path == "/rw/panel/opmode":
                self._json([{"opmode": ctl.opmode}])
            elif path == "/rw/rapid/execution":
                self._json([{"ctrlexecstate": ctl.execution, "cycle": "forever"}])
            elif path == "/rw/rapid/tasks":
                self._json([{"name": "T_ROB1", "type": "normal", "taskstate": "started", "excstate": "ready",
                             "active": "On", "motiontask": "TRUE"}])
            elif path == SYMBOL:
                self._json([{"value": ctl.keep_running}])
            else:
                self._error(400, f"no such resource {path}")

        def do_POST(self) -> None:
            url = urllib.parse.urlparse(self.path)
            action = urllib.parse.parse_qs(url.query).get("action", [""])[0]
            length = int(self.headers.get("Content-Length") or 0)
            form = urllib.parse.parse_qs(self.rfile.read(length).decode())
            ctl.calls.append(f"POST {url.path} {action}")
            if url.path == "/rw/panel/ctrlstate" and action == "setctrlstate":
                if ctl.opmode != "AUTO":
                    return self._error(400, "Operation not allowed in manual mode")
                ctl.ctrlstate = form["ctrl-state"][0]
            elif url.path == "/rw/rapid/execution" and action == "resetpp":
                ctl.resetpp += 1
            elif url.path == "/rw/rapid/execution" and action == "start":
                if ctl.ctrlstate != "motoron":
                    return self._error(400, "Motors off")
                ctl.execution = "running"
            elif url.path == "/rw/rapid/execution" and action == "stop":
                ctl.execution = "stopped"
            elif url.path == SYMBOL and action == "set":
                ctl.keep_running = form["value"][0]
            else:
                return self._error(400, f"no such action {action} on {url.path}")
            self._done()

    return Handler


@pytest.fixture
def controller(request) -> Iterator[tuple[Irc5Rws, str]]:
    ctl = Irc5Rws(opmode=getattr(request, "param", "AUTO"))
    server = ThreadingHTTPServer(("127.0.0.1", 0), _handler(ctl))
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield ctl, f"http://127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        server.server_close()


def _arm(url: str, action: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "app", "arm", action, "--url", url], cwd=ROOT,
                          capture_output=True, text=True, timeout=60, env={**os.environ, "PYTHONPATH": str(ROOT)})


def test_a_session_from_motors_on_to_a_clean_end(controller) -> None:
    ctl, url = controller
    first = _arm(url, "status")
    assert first.returncode == 0, first.stderr
    assert json.loads(first.stdout) == {"controller": "motoroff", "operation_mode": "AUTO", "rapid": "stopped",
                                        "keep_running": True}
    refused = _arm(url, "start")  # RAPID runs only with the motors on
    assert refused.returncode == 1 and "motors on" in refused.stderr and ctl.execution == "stopped"
    assert json.loads(_arm(url, "motors-on").stdout)["controller"] == "motoron"
    started = json.loads(_arm(url, "start").stdout)
    assert started["rapid"] == "running" and ctl.resetpp == 1  # from main: the arm goes to its start first
    ended = json.loads(_arm(url, "end").stdout)
    assert ended["keep_running"] is False and ctl.keep_running == "FALSE"
    assert json.loads(_arm(url, "stop").stdout)["rapid"] == "stopped"


@pytest.mark.parametrize("controller", ["MANR"], indirect=True)
def test_motors_on_in_manual_mode_is_the_enabling_devices(controller) -> None:
    ctl, url = controller
    out = _arm(url, "motors-on")
    assert out.returncode == 1 and "automatic mode" in out.stderr and "MANR" in out.stderr
    assert ctl.ctrlstate == "motoroff" and not any("setctrlstate" in c for c in ctl.calls)


def test_an_unreachable_controller_is_a_clear_error() -> None:
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        url = f"http://127.0.0.1:{s.getsockname()[1]}"
    out = _arm(url, "status")
    assert out.returncode == 1 and out.stderr.startswith("error: reading the controller state on " + url)
