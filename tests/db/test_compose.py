"""docker-compose.yml runs the station with `make run` against the PostgreSQL service."""

from __future__ import annotations

import re
from pathlib import Path

import yaml
from sqlalchemy.engine import make_url

REPO = Path(__file__).resolve().parents[2]


def test_compose_runs_make_run_against_the_db_service() -> None:
    compose = yaml.safe_load((REPO / "docker-compose.yml").read_text())
    services = compose["services"]
    db, station = services["db"], services["station"]
    assert db["image"].startswith("postgres:15")
    assert "healthcheck" in db and db["volumes"]
    command = station["command"]
    assert (command if isinstance(command, str) else " ".join(command)) == "make run"
    assert re.search(r"^run:", (REPO / "Makefile").read_text(), re.MULTILINE)  # the README's `make run`
    env = station["environment"]
    url = make_url(env["STATION_DATABASE_URL"])
    assert (url.drivername, url.host) == ("postgresql+psycopg", "db")
    assert (url.username, url.password, url.database) == (db["environment"]["POSTGRES_USER"],
                                                          db["environment"]["POSTGRES_PASSWORD"],
                                                          db["environment"]["POSTGRES_DB"])
    assert env["STATION_HOST"] == "0.0.0.0"
    assert {"8000:8000", "8080:8080"} <= set(station["ports"])
    assert station["depends_on"]["db"]["condition"] == "service_healthy"
    if "build" in station:
        dockerfile = (REPO / "Dockerfile").read_text()
        assert re.search(r'^CMD \["make", "run"\]', dockerfile, re.MULTILINE)
    else:
        assert station["image"].startswith("python:3.11")
