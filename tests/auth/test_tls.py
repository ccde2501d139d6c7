"""HTTPS for a tablet on the lab network (issue 23, item 10): the station serves it itself, and says when
it answers other machines in clear text."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
from pydantic import ValidationError

from app.__main__ import main
from app.settings import Settings
from tests.app.station_process import REPO, free_port, script_token


def test_a_station_on_the_network_without_tls_says_so_and_one_with_it_does_not(tmp_path) -> None:
    (tmp_path / "c.pem").write_text("x")
    (tmp_path / "k.pem").write_text("x")
    assert "clear text" in (Settings(host="0.0.0.0", _env_file=None).clear_text_warning() or "")
    assert Settings(host="127.0.0.1", _env_file=None).clear_text_warning() is None
    with_tls = Settings(host="0.0.0.0", tls_certfile=tmp_path / "c.pem", tls_keyfile=tmp_path / "k.pem", _env_file=None)
    assert with_tls.clear_text_warning() is None and with_tls.scheme == "https"
    with pytest.raises(ValidationError, match="both STATION_TLS_CERTFILE and STATION_TLS_KEYFILE"):
        Settings(tls_certfile=tmp_path / "c.pem", _env_file=None)
    with pytest.raises(ValidationError, match="is not a file"):
        Settings(tls_certfile=tmp_path / "none.pem", tls_keyfile=tmp_path / "k.pem", _env_file=None)


@pytest.mark.integration  # openssl and a station process on a port
def test_tls_init_makes_a_pair_the_station_serves_https_with(tmp_path, capsys) -> None:
    out = tmp_path / "tls"
    assert main(["tls", "init", "--dir", str(out), "--name", "127.0.0.1", "--name", "station.lab"]) == 0
    printed = capsys.readouterr().out
    assert f"STATION_TLS_CERTFILE={out / 'cert.pem'}" in printed and oct((out / "key.pem").stat().st_mode)[-3:] == "600"
    text = subprocess.run(["openssl", "x509", "-in", str(out / "cert.pem"), "-noout", "-text"],
                          capture_output=True, text=True, check=True).stdout
    assert "IP Address:127.0.0.1" in text and "DNS:station.lab" in text
    assert main(["tls", "init", "--dir", str(out)]) == 2, "never overwrites a pair"

    port = free_port()
    env = {**os.environ, "STATION_DATA_DIR": str(tmp_path / "data"), "STATION_PORT": str(port),
           "STATION_VISER_PORT": "0", "STATION_PEDAL_PORT": "none", "STATION_BUTTONS_PORT": "none",
           "STATION_ARM": "sim", "STATION_TLS_CERTFILE": str(out / "cert.pem"),
           "STATION_TLS_KEYFILE": str(out / "key.pem"), "PYTHONPATH": str(REPO)}
    env.pop("STATION_DATABASE_URL", None)
    token = script_token(env, tmp_path)
    log = (tmp_path / "station.log").open("w")
    proc = subprocess.Popen([sys.executable, "-m", "app"], cwd=tmp_path, env=env, stdout=log, stderr=subprocess.STDOUT)
    try:
        base = f"https://127.0.0.1:{port}"
        with httpx.Client(base_url=base, verify=str(out / "cert.pem"), timeout=5) as tablet:
            deadline = time.monotonic() + 90
            while True:
                try:
                    me = tablet.get("/api/me", headers={"Authorization": f"Bearer {token}"})
                    break
                except httpx.TransportError:
                    if proc.poll() is not None or time.monotonic() > deadline:
                        raise AssertionError((tmp_path / "station.log").read_text()[-2000:]) from None
                    time.sleep(0.2)
            assert me.status_code == 200 and me.json()["name"] == "script"
            assert tablet.get("/login").status_code == 200
            csrf = [c for c in tablet.cookies.jar if c.name == "station_csrf"]
            assert csrf and all(c.secure for c in csrf), "over https the cookies are Secure"
        with pytest.raises(httpx.TransportError):
            httpx.get(f"http://127.0.0.1:{port}/login", timeout=5)  # no clear text on the same port
    finally:
        proc.terminate()
        proc.wait(30)
        log.close()
    assert "https://127.0.0.1" in Path(tmp_path / "station.log").read_text()
