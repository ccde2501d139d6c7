"""`python -m app`: start the station with the settings from the environment (what `make run` does)."""

from __future__ import annotations

import logging
import sys

import uvicorn
from pydantic import ValidationError

from app.main import create_app
from app.settings import Settings


def main() -> int:
    try:
        settings = Settings()
    except ValidationError as exc:
        print(f"error: bad STATION_* setting:\n{exc}", file=sys.stderr)
        return 2
    logging.basicConfig(level=settings.log_level.upper(),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    print(f"station: http://{settings.host}:{settings.port}  (pedal: {settings.pedal_port}, "
          f"database: {settings.db_url})", flush=True)
    # uvicorn's own access log would be one INFO line per request: the app logs requests at DEBUG
    # a websocket message is held to the body limit too: the routes only send, so nothing larger is needed
    uvicorn.run(create_app(settings), host=settings.host, port=settings.port, log_level=settings.log_level,
                access_log=False, ws_max_size=settings.max_body_bytes)
    return 0


if __name__ == "__main__":
    sys.exit(main())
