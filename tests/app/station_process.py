"""A station as `make run` starts it (`python -m app` in a process of its own), for tests and benchmarks
that need real HTTP, real signals, or a server that shares no GIL with its clients."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx

from tests.signin import users_command

REPO = Path(__file__).resolve().parents[2]
TOKENS: dict[str, str] = {}
"""base URL -> the API token of the script account station_process made (every route needs a sign-in)."""


def auth(base: str) -> dict[str, str]:
    """The headers a script sends to the station at ``base``."""
    return {"Authorization": f"Bearer {TOKENS[base]}"}


def script_token(env: dict[str, str], cwd: Path, *, account: str = "script", role: str = "experimenter") -> str:
    """An experimenter account for scripts and its token, made with `python -m app users` on the station's
    database (as a lab would)."""
    out = ""
    with contextlib.chdir(cwd):  # a relative STATION_DATA_DIR means what it means to the station
        for args in (["add", account, "--role", role, "--no-password"], ["token", account]):
            code, out, err = users_command(args, env)
            if code != 0:
                raise RuntimeError(f"python -m app users {' '.join(args)} exited {code}: {err}")
    return out.strip()


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def connected(base: str, pedal: bool = True) -> bool:
    """True once the station answers and (``pedal``) its pedal link is up."""
    try:
        health = httpx.get(f"{base}/api/health", headers=auth(base), timeout=2).json()
        return bool(health["link"]["connected"]) if pedal else "status" in health
    except (httpx.HTTPError, KeyError, TypeError, ValueError):
        return False


@contextlib.contextmanager
def station_process(data_dir: Path, *, extra_env: dict[str, str] | None = None,
                    start_timeout_s: float = 90.0, account: str = "script",
                    own_group: bool = False, pedal: bool = True) -> Iterator[tuple[subprocess.Popen, str]]:
    """Start `python -m app` on a free port with its data in `data_dir`; yield (process, base URL) once
    the pedal is connected (or, ``pedal=False``, once it answers); SIGKILL it (by pid) on the way out if it
    is still running. `own_group`: in a session and process group of its own, as a terminal runs it (a
    signal to the group spares the tests)."""
    data_dir.mkdir(parents=True, exist_ok=True)
    port = free_port()
    env = {**os.environ, "STATION_DATA_DIR": str(data_dir / "data"), "STATION_PORT": str(port),
           "STATION_VISER_PORT": "0", "PYTHONPATH": str(REPO)}
    env.pop("STATION_DATABASE_URL", None)  # the station's own SQLite file in its data folder, unless given
    env.update(extra_env or {})
    base = f"http://127.0.0.1:{port}"
    TOKENS[base] = script_token(env, data_dir, account=account)
    with (data_dir / "station.log").open("w") as log:
        proc = subprocess.Popen([sys.executable, "-m", "app"], cwd=data_dir, env=env, stdout=log,
                                stderr=subprocess.STDOUT, start_new_session=own_group)
        try:
            deadline = time.monotonic() + start_timeout_s
            while not connected(base, pedal):
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"the station did not start: {(data_dir / 'station.log').read_text()[-3000:]}")
                time.sleep(0.2)
            yield proc, base
        finally:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(15)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait(5)
