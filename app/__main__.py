"""`python -m app`: start the station with the settings from the environment (what `make run` does).

`python -m app users ...` manages accounts (app/auth/cli.py).
"""

from __future__ import annotations

import logging
import sys

import uvicorn
from pydantic import ValidationError

from app.main import create_app
from app.settings import Settings


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["users"]:  # accounts: app/auth/cli.py
        from app.auth.cli import main as users_main

        return users_main(argv[1:])
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        settings = Settings()
    except ValidationError as exc:
        print(f"error: bad STATION_* setting:\n{exc}", file=sys.stderr)
        return 2
    print(f"station: http://{settings.host}:{settings.port}  (pedal: {settings.pedal_port}, "
          f"database: {settings.db_url})", flush=True)
    uvicorn.run(create_app(settings), host=settings.host, port=settings.port, log_level="info")
    return 0


if __name__ == "__main__":
    sys.exit(main())
