"""One Settings object for the station, read from STATION_* environment variables and `.env`.

Every knob an experimenter may turn lives here and is validated at start, so a typo fails fast with a
message instead of surfacing mid-session.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Literal

from pydantic import Field, SecretStr, ValidationError, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict, SettingsError

OFFLOAD_BYTES = 64 * 1024
"""Not a knob: a JSON body larger than this is parsed in a worker thread (app.api.intake, and the body
read of app.auth.deps); parsing this much takes ~0.5 ms, below it the thread hop costs more. Kept here,
beside `max_body_bytes`, so the API and the auth packages both take it from below and not from each other."""


class Settings(BaseSettings):
    """Station configuration. `virtual` for a port spawns the matching virtual device behind a pty."""

    model_config = SettingsConfigDict(env_prefix="STATION_", env_file=".env", extra="ignore")

    pedal_port: str = Field(
        "virtual",
        description="Serial device or pyserial URL of the pedal (e.g. /dev/ttyACM0); 'virtual' spawns the "
        "virtual pedal; 'sim' runs the pedal firmware on an emulated Mega (docs/FIRMWARE.md); 'none' runs "
        "without a pedal.",
    )
    buttons_port: str = Field(
        "virtual",
        description="Serial device or URL of the six-button foot box; 'virtual' spawns one; 'sim' runs its "
        "firmware on an emulated Mega; 'none' disables it.",
    )
    board_port: str = Field(
        "none",
        description="Serial device or URL of the task boards' Mega (SPEC §5 BOARD frames: peg presses, wire "
        "contacts); 'virtual' spawns a virtual board (driven at /api/virtual/board); 'sim' runs its firmware "
        "on an emulated Mega; 'none': the simulated arm's contacts score the tasks. With a board, presses and "
        "wire contacts are the board's (docs/ARM.md).",
    )
    host: str = Field("127.0.0.1", description="Address the web server binds to.")
    port: int = Field(8000, ge=1, le=65535, description="Port of the web server.")
    tls_certfile: Path | None = Field(
        None, description="PEM certificate: the station serves https itself (a tablet on the lab network "
        "signs in without its password crossing in clear text); `python -m app tls init` makes a "
        "self-signed one. Set with STATION_TLS_KEYFILE.")
    tls_keyfile: Path | None = Field(None, description="PEM private key of STATION_TLS_CERTFILE.")
    viser_port: int = Field(8080, ge=0, le=65535, description="Port of the viser 3D view; 0 disables it.")
    viser_host: str = Field(
        "127.0.0.1", description="Address the viser 3D view binds to. Loopback by default: viser has no "
        "sign-in, so pages reach it only through the station's /view/ (signed in, any role); another "
        "address lets other hosts watch without signing in.")
    view_hz: float = Field(
        30.0, gt=0, le=30, description="Most scene updates a second the 3D view sends (it sends only what "
        "changed, and viser's page draws only on a change: this caps the frames a second a page draws, SPEC §8; "
        "lower it on a machine without a GPU).")
    replay_port: int = Field(
        8081, ge=0, le=65535, description="Port of the trial replay's own viser view, bound to viser_host and relayed at "
        "/replay-view/ behind the sign-in (docs/REPLAY_AND_LSL.md), "
        "started on the first replay; 0 picks a free port.")
    lsl: bool = Field(
        False, description="Publish the pedal, the command, the tool pose and the study's markers as Lab "
        "Streaming Layer outlets (docs/REPLAY_AND_LSL.md).")
    data_dir: Path = Field(Path("data"), description="Folder for the SQLite database and exports.")
    database_url: str | None = Field(
        None, description="SQLAlchemy URL; default sqlite:///<data_dir>/station.db."
    )
    site: str | None = Field(
        None, min_length=1, max_length=40, pattern=r"^[A-Za-z0-9_.-]+$",
        description="This station's site when several stations share one PostgreSQL database (multi-site, "
        "docs/MULTISITE.md): recorded on every trial, capture, session, event and audit row, and what "
        "'here' means (the running trial). Required on a database other sites write to; refused on SQLite.")
    spool_dir: Path | None = Field(
        None, description="Where samples the database could not take are kept until it is back "
        "(multi-site); default <data_dir>/spool.")
    pedal_rate_hz: int = Field(
        1000, ge=1, le=1700, description="Sample rate asked of the pedal (SET_RATE) and of the virtual pedal; "
        "500 kbaud carries about 1 700 frames/s (SPEC §8)."
    )
    buttons_rate_hz: int = Field(200, ge=1, le=2000, description="Frame rate of the (virtual) button box.")
    baudrate: int = Field(500_000, gt=0, description="Serial baud rate (SPEC §5: 500 000 on the Mega).")
    calibration_file: Path | None = Field(
        None, description="Pedal calibration JSON; default the shipped hardware/calibration/pedal_v1.json."
    )
    arm: Literal["virtual", "egm", "sim"] = Field(
        "virtual", description="The slave arm. 'egm': an IRC5 over EGM, the loop answering each of its 4 ms "
        "messages; 'virtual': the same with the virtual controller, a process owning pybullet's IRB120 and "
        "the task board (python -m app.sim.controller); 'sim': pybullet's IRB120 inside the control loop, "
        "ticking at control_rate_hz (docs/ARM.md).")
    arm_port: int = Field(
        6510, ge=0, le=65535, description="UDP port the station listens on for the controller's EGM "
        "messages (the IRC5's UDPUC remote port, hardware/arm/rapid/SIO.cfg); 0 picks a free one.")
    arm_controller: str | None = Field(
        None, description="The IRC5's IP address: with STATION_ARM=egm, EGM messages from any other "
        "address are ignored (default: whoever sends).")
    arm_rws_url: str | None = Field(
        None, description="The IRC5's Robot Web Services address for `python -m app arm` (motors on, start "
        "and end FootStationEGM, its state); default http://192.168.125.1, the service port.")
    arm_start_speed_mm_s: float = Field(
        50.0, gt=0, le=250, description="STATION_ARM=egm: the tool's speed on the way to a run's start "
        "(over a safe height, across, down; docs/ARM.md).")
    control_rate_hz: int = Field(1000, ge=100, le=2000, description="Control tick rate of the arm loop.")
    control_process: bool = Field(
        True, description="Run the control loop in a process of its own (its tick never waits for the web "
        "server's GIL; `make bench` measures both). false: a thread of the station process, the earlier "
        "design, kept for comparison.")
    control_late_ms: float = Field(
        10.0, gt=0, le=1000, description="A control tick starting this late stops the arm (watchdog; it "
        "moves again from neutral input) and is recorded as a `watchdog` event.")
    control_late_run: int = Field(
        50, ge=1, le=100_000, description="This many control ticks in a row, each more than one period late, "
        "stop the arm too (watchdog).")
    control_nice: int = Field(
        -10, ge=-20, le=19, description="Nice value of the control process and of the virtual devices and "
        "controller the station starts, so that on a shared machine the loop and what it reads go before the "
        "web server and a browser (negative needs root or CAP_SYS_NICE; without, they run at the default "
        "and the station says so once).")
    min_free_mb: int = Field(
        500, ge=0, le=10_000_000, description="Free space the data folder must have for a new trial to start "
        "(an A3 subject records about 150 MB at most); below it a trial start is refused (507), below twice it "
        "the console warns. 0 turns the check off.")
    study_file: Path | None = Field(None, description="Study definition JSON; default experiments/a3.json.")
    max_body_bytes: int = Field(
        1 << 20, ge=1024, description="Largest request body accepted (bytes); a larger one is answered 413 "
        "before it is read, so no client can hold the server (and the e-stop) with a flood.")
    max_model_body_bytes: int = Field(
        8 << 20, ge=1024, description="Largest body of POST /api/subjects/{id}/mapping-models: a kNN "
        "model carries its training samples (6 000 of them are about 1.5 MB of JSON).")
    log_level: Literal["debug", "info", "warning"] = Field(
        "info", description="Station log level; 'debug' adds one line per HTTP request.")
    allowed_hosts: list[str] = Field(
        ["127.0.0.1", "localhost", "[::1]"], description="Host names the station answers to (the Host "
        "header, without the port; JSON list in STATION_ALLOWED_HOSTS). Any other Host gets 400: a page on "
        "another site cannot reach the station by DNS rebinding. The bind address is added when it is one.")
    secret_key: SecretStr | None = Field(
        None, description="Signs session cookies and CSRF tokens; default a random key kept in "
        "<data_dir>/secret_key (created on the first start, readable by its owner only).")
    session_hours: float = Field(12.0, gt=0, le=24 * 7, description="A page sign-in lasts this long.")
    environment: Literal["development", "production"] = Field(
        "development", description="'production' refuses virtual and emulated devices and a simulated arm."
    )

    @field_validator("database_url")
    @classmethod
    def _a_database_the_station_speaks(cls, v: str | None) -> str | None:
        if v is None:
            return v
        scheme = v.split("://", 1)[0].lower() if "://" in v else ""
        if scheme.split("+", 1)[0] not in ("sqlite", "postgresql"):
            raise ValueError(f"{v!r} is not a database the station speaks: use sqlite:///<path> or "
                             "postgresql+psycopg://user@host:port/db")
        return v

    @field_validator("study_file")
    @classmethod
    def _a_study_file_that_is_there(cls, v: Path | None) -> Path | None:
        if v is not None and not v.is_file():
            raise ValueError(f"{str(v)!r} is not a file: the path of a study definition JSON "
                             "(experiments/a3.json is the default, docs/STUDY.md)")
        return v

    @model_validator(mode="after")
    def _tls_both_or_neither(self) -> Settings:
        files = {"STATION_TLS_CERTFILE": self.tls_certfile, "STATION_TLS_KEYFILE": self.tls_keyfile}
        given = {name: path for name, path in files.items() if path is not None}
        if given and len(given) != 2:
            raise ValueError("https needs both STATION_TLS_CERTFILE and STATION_TLS_KEYFILE "
                             "(`python -m app tls init` makes both)")
        for name, path in given.items():
            if not path.is_file():
                raise ValueError(f"{name}={str(path)!r} is not a file")
        return self

    @property
    def scheme(self) -> str:
        return "https" if self.tls_certfile is not None else "http"

    def clear_text_warning(self) -> str | None:
        """What to say at start when the station answers other machines without TLS (None: it does not)."""
        if self.tls_certfile is not None or self.host in ("127.0.0.1", "localhost", "::1"):
            return None
        return (f"the station answers on {self.host}:{self.port} without TLS: passwords and session cookies "
                "cross the network in clear text. Set STATION_TLS_CERTFILE and STATION_TLS_KEYFILE "
                "(`python -m app tls init` makes a self-signed pair) or put it behind an https proxy "
                "(docs/ACCOUNTS.md)")

    @field_validator("pedal_port", "buttons_port", "board_port")
    @classmethod
    def _port_not_blank(cls, v: str) -> str:
        if not v.strip():
            raise ValueError("must be a device path, a pyserial URL, 'virtual', 'sim' or 'none'")
        return v.strip()

    @model_validator(mode="after")
    def _refuse_unsafe_production(self) -> Settings:
        emulated = {"virtual", "sim"} & {self.pedal_port, self.buttons_port, self.board_port}
        if self.environment == "production" and emulated:
            raise ValueError(f"production refuses a {'/'.join(sorted(emulated))} device: set "
                             "STATION_PEDAL_PORT, STATION_BUTTONS_PORT and STATION_BOARD_PORT to the Megas' ports")
        if self.environment == "production" and self.arm != "egm":
            raise ValueError(f"production refuses a simulated arm (STATION_ARM={self.arm}): set STATION_ARM=egm "
                             "and STATION_ARM_CONTROLLER to the IRC5's address")
        return self

    @model_validator(mode="after")
    def _site_needs_a_shared_database(self) -> Settings:
        if self.site == "local":
            raise ValueError("STATION_SITE 'local' is the name of a single station's records; give the site "
                             "its own name (e.g. the lab's city), or unset it")
        if self.site is not None and self.db_url.startswith("sqlite"):
            raise ValueError(
                f"STATION_SITE={self.site!r} names a site of a shared study, but the database is SQLite, "
                "one station's own file that no other site can write to: set STATION_DATABASE_URL to the "
                "shared PostgreSQL database (postgresql+psycopg://...), or unset STATION_SITE for a "
                "single-station study")
        return self

    @property
    def spool_path(self) -> Path:
        """The spool folder in use (samples kept while the database is unreachable)."""
        return self.spool_dir or self.data_dir / "spool"

    @property
    def hosts(self) -> frozenset[str]:
        """The allowed Host names, lower case, with the bind address when it names one host."""
        hosts = {h.strip().lower() for h in self.allowed_hosts if h.strip()}
        if self.host not in ("0.0.0.0", "::", ""):
            hosts.add(f"[{self.host}]" if ":" in self.host else self.host.lower())
        return frozenset(hosts)

    @property
    def study_path(self) -> Path:
        """The study definition in use: the explicit file or the shipped A3 protocol."""
        return self.study_file or Path(__file__).resolve().parents[1] / "experiments" / "a3.json"

    @property
    def db_url(self) -> str:
        """The database URL in use: the explicit one or the SQLite file in the data folder."""
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.data_dir / 'station.db').resolve()}"


class BadSetting(ValueError):
    """A STATION_* setting the station cannot use; its message names it and says what it takes."""


def settings_from_env() -> Settings:
    """The settings of the environment (and .env); a bad one is a `BadSetting`, never a traceback."""
    try:
        return Settings()
    except ValidationError as exc:
        raise BadSetting(f"\n{exc}") from None
    except SettingsError as exc:  # a list or a mapping that is not JSON: before any validator runs
        found = re.search(r'field "(\w+)"', str(exc))
        if found is None:
            raise BadSetting(str(exc)) from None
        name = found.group(1)
        env = f"STATION_{name.upper()}"
        field = Settings.model_fields.get(name)
        what = field.description if field is not None and field.description else ""
        raise BadSetting(f"{env}={os.environ.get(env, '')!r} is not valid JSON; it takes a JSON value. {what}"
                         .strip()) from None
