"""Run every tests/benchmarks/bench_*.py main() in name order (`make bench`).

One failing benchmark must not hide the others' figures, so each runs in turn and errors are printed;
the exit status is 1 if any raised, so CI still notices.
"""

from __future__ import annotations

import importlib
import logging
import sys
import traceback
from pathlib import Path

logger = logging.getLogger(__name__)


def run_all() -> int:
    """Run each benchmark; return the process exit code (0 if none raised)."""
    names = sorted(path.stem for path in Path(__file__).parent.glob("bench_*.py"))
    failed: list[str] = []
    for name in names:
        print(f"\n=== {name} ===", flush=True)
        try:
            module = importlib.import_module(f"{__package__}.{name}")
            module.main()
        except Exception:  # a broken benchmark is reported, the rest still run
            traceback.print_exc()
            failed.append(name)
    if failed:
        print(f"\n{len(failed)} of {len(names)} benchmarks raised: {', '.join(failed)}", file=sys.stderr)
        return 1
    print(f"\nall {len(names)} benchmarks ran")
    return 0


if __name__ == "__main__":
    sys.exit(run_all())
