"""`python -m app.tasks demo {peg,wire} --interface {pedal,buttons}`: the task tools' command line."""

from __future__ import annotations

import sys

from app.tasks.demo import main

if __name__ == "__main__":
    sys.exit(main())
