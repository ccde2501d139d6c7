"""`python -m app.mapping`: see app/mapping/cli.py."""

from __future__ import annotations

import sys

from app.mapping.cli import main

if __name__ == "__main__":
    sys.exit(main())
