"""`python -m app`: start the station (what `make run` does); `python -m app <command> ...` for the rest.

Why a dispatcher: the station is started with no arguments, exactly as before; tools that work on its
records sit beside it as subcommands (``audit verify``, ``users`` for accounts), each on the same STATION_*
settings, and ``demo`` runs one whole trial headless with the virtual operator (app/demo.py).
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

from app.settings import BadSetting, Settings, settings_from_env

logger = logging.getLogger(__name__)


def _settings() -> Settings | None:
    try:
        return settings_from_env()
    except BadSetting as exc:
        print(f"error: bad STATION_* setting: {exc}", file=sys.stderr)
        return None


def _database_url() -> str | None:
    """The station's database from its settings (None, said, when a setting is bad)."""
    settings = _settings()
    return None if settings is None else settings.db_url


def serve() -> int:
    import uvicorn

    from app.main import create_app

    settings = _settings()
    if settings is None:
        return 2
    logging.basicConfig(level=settings.log_level.upper(),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    print(f"station: {settings.scheme}://{settings.host}:{settings.port}  (pedal: {settings.pedal_port}, "
          f"database: {settings.db_url})", flush=True)
    warning = settings.clear_text_warning()
    if warning:
        logger.warning(warning)
    # uvicorn's own access log would be one INFO line per request: the app logs requests at DEBUG
    # a websocket message is held to the body limit too: the routes only send, so nothing larger is needed
    uvicorn.run(create_app(settings), host=settings.host, port=settings.port, log_level=settings.log_level,
                access_log=False, ws_max_size=settings.max_body_bytes,
                ssl_certfile=settings.tls_certfile, ssl_keyfile=settings.tls_keyfile)
    return 0


def tls_init(out_dir: Path | None, names: list[str], days: int) -> int:
    """A self-signed certificate and key for the station's names (openssl), and the settings to use them."""
    import ipaddress
    import shutil
    import socket
    import subprocess

    if out_dir is None:
        settings = _settings()
        if settings is None:
            return 2
        out_dir = settings.data_dir / "tls"
    openssl = shutil.which("openssl")
    if openssl is None:
        print("error: openssl is not installed (apt-get install openssl)", file=sys.stderr)
        return 2
    names = names or ["localhost", "127.0.0.1", socket.gethostname()]
    alt = []
    for name in dict.fromkeys(names):
        try:
            ipaddress.ip_address(name)
            alt.append(f"IP:{name}")
        except ValueError:
            alt.append(f"DNS:{name}")
    cert, key = out_dir / "cert.pem", out_dir / "key.pem"
    if cert.exists() or key.exists():
        print(f"error: {cert} or {key} exists; remove them first to make a new pair", file=sys.stderr)
        return 2
    out_dir.mkdir(parents=True, exist_ok=True)
    done = subprocess.run([openssl, "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-sha256", "-days", str(days),
                           "-keyout", str(key), "-out", str(cert), "-subj", f"/CN={names[0]}",
                           "-addext", "subjectAltName=" + ",".join(alt)], capture_output=True, text=True)
    if done.returncode != 0:
        print(f"error: openssl failed: {done.stderr.strip()[-500:]}", file=sys.stderr)
        return 1
    key.chmod(0o600)
    print(f"STATION_TLS_CERTFILE={cert}\nSTATION_TLS_KEYFILE={key}\n# for {', '.join(alt)}; valid {days} days. "
          "A browser asks once to trust it (or install cert.pem on the tablet).")
    return 0


def audit_verify(database_url: str | None) -> int:
    """Check the audit hash chain; exit 0 when intact, 1 naming the first broken row."""
    from app.db.audit_chain import verify_chain
    from app.db.session import make_engine, make_sessionmaker

    url = database_url or _database_url()
    if url is None:
        return 2
    engine = make_engine(url)
    try:
        with make_sessionmaker(engine)() as session:
            report = verify_chain(session)
    finally:
        engine.dispose()
    print(report.describe())
    return 0 if report.ok else 1


def db_snapshot(out: Path, database_url: str | None) -> int:
    """Copy the station's SQLite database to `out` with SQLite's backup API: a consistent copy, taken
    while the station records (a page at a time, so its writers wait for no more than a step), that an
    analyst can open in any tool without locking the station's own file."""
    import sqlite3

    from sqlalchemy.engine import make_url

    url = database_url or _database_url()
    if url is None:
        return 2
    parsed = make_url(url)
    if parsed.get_backend_name() != "sqlite" or not parsed.database or parsed.database == ":memory:":
        print(f"error: {parsed.render_as_string(hide_password=True)} is not a SQLite file: on PostgreSQL read a "
              "replica, pg_dump, or the export (docs/RECORDS.md)", file=sys.stderr)
        return 2
    source = Path(parsed.database)
    if not source.is_file():
        print(f"error: no database at {source}", file=sys.stderr)
        return 2
    if out.exists():
        print(f"error: {out} exists; the snapshot never overwrites a file", file=sys.stderr)
        return 2
    src = sqlite3.connect(f"file:{source}?mode=ro", uri=True, timeout=30)
    dst = sqlite3.connect(out)
    try:
        src.backup(dst, pages=256)
    finally:
        dst.close()
        src.close()
    print(f"{out}: a copy of {source} ({out.stat().st_size} bytes)")
    return 0


def arm_program(action: str, *, url: str | None, user: str | None, password: str | None) -> int:
    """One RWS action on the IRC5; prints the controller's state after it as JSON. Exit 1 when refused."""
    import json

    from hardware.arm.rws import DEFAULT_URL, ArmProgram, RwsError

    if url is None:
        settings = _settings()
        if settings is None:
            return 2
        url = settings.arm_rws_url or DEFAULT_URL
    program = ArmProgram(url, username=user, password=password)
    do = {"status": program.state, "motors-on": program.motors_on, "start": program.start, "end": program.end,
          "stop": program.stop}[action]
    try:
        state = do()
    except RwsError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(state.as_dict()))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args:
        return serve()
    if args[0] == "users":  # accounts: add, token, list, disable (app/auth/cli.py)
        from app.auth.cli import main as users_main

        return users_main(args[1:])
    if args[0] == "demo":  # one trial with the virtual operator, JSON on stdout (app/demo.py)
        from app.demo import main as demo_main

        return demo_main(args[1:])
    parser = argparse.ArgumentParser(prog="python -m app", description="The foot-interface study station.")
    commands = parser.add_subparsers(dest="command", required=True)
    commands.add_parser("serve", help="start the station (the same as no arguments)")
    # listed for --help only: `users` and `demo` parse their own options and are dispatched above
    commands.add_parser("users", help="accounts: add, token, list, disable")
    commands.add_parser("demo", help="run one peg or wire trial headless with the virtual operator; print JSON")
    arm = commands.add_parser("arm", help="the IRC5's program over Robot Web Services: status, motors-on, "
                              "start, end, stop (docs/ARM.md)")
    arm.add_argument("action", choices=("status", "motors-on", "start", "end", "stop"))
    arm.add_argument("--url", default=None, help="the controller's RWS address (default STATION_ARM_RWS_URL, "
                     "else http://192.168.125.1, the service port)")
    arm.add_argument("--user", default=None, help="RWS user (default the controller's 'Default User')")
    arm.add_argument("--password", default=None, help="RWS password (default the controller's default)")
    audit = commands.add_parser("audit", help="the audit log")
    audit_commands = audit.add_subparsers(dest="audit_command", required=True)
    verify = audit_commands.add_parser("verify", help="check the audit log's hash chain")
    verify.add_argument("--database-url", default=None,
                        help="database to check (default: STATION_DATABASE_URL / the station's settings)")
    db = commands.add_parser("db", help="the station's database")
    db_commands = db.add_subparsers(dest="db_command", required=True)
    snapshot = db_commands.add_parser("snapshot", help="a consistent copy of the SQLite database to read "
                                      "while the station runs (SQLite's backup API)")
    snapshot.add_argument("out", type=Path, help="the copy's path (must not exist)")
    snapshot.add_argument("--database-url", default=None,
                          help="database to copy (default: STATION_DATABASE_URL / the station's settings)")
    tls = commands.add_parser("tls", help="https for the station")
    tls_commands = tls.add_subparsers(dest="tls_command", required=True)
    tls_make = tls_commands.add_parser("init", help="make a self-signed certificate and key (openssl)")
    tls_make.add_argument("--dir", type=Path, default=None, help="where (default <data dir>/tls)")
    tls_make.add_argument("--name", action="append", default=[],
                          help="a host name or address the tablet uses (repeat; default localhost, 127.0.0.1 and "
                          "this machine's name)")
    tls_make.add_argument("--days", type=int, default=825, help="validity (default 825, what browsers accept)")
    ns = parser.parse_args(args)
    if ns.command == "tls":
        return tls_init(ns.dir, ns.name, ns.days)
    if ns.command == "serve":
        return serve()
    if ns.command == "db":
        return db_snapshot(ns.out, ns.database_url)
    if ns.command == "arm":
        return arm_program(ns.action, url=ns.url, user=ns.user, password=ns.password)
    return audit_verify(ns.database_url)


if __name__ == "__main__":
    sys.exit(main())
