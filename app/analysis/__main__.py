"""``python -m app.analysis``: the study report from an export zip, and the simulated study that checks it.

    python -m app.analysis report --export all.zip --out DIR
    python -m app.analysis simulate --subjects N --out DIR [--seed S] [--definition experiments/tiny.json]
        [--generated]

Exit codes: 0 done (simulate: and the truth was recovered), 1 simulate did not recover the truth,
2 bad arguments or an unreadable export.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
from pathlib import Path

logger = logging.getLogger(__name__)

EXIT_OK = 0
EXIT_NOT_RECOVERED = 1
EXIT_BAD_INPUT = 2


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m app.analysis", description="The study's analysis.")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("report", help="analyse an export zip: report.html, numbers.csv, measures.csv, figures/")
    r.add_argument("--export", required=True, type=Path, help="the station's all.zip (GET /api/export/all.zip)")
    r.add_argument("--out", required=True, type=Path, help="directory to write the report into")
    r.add_argument("--seed", type=int, default=0, help="bootstrap seed (default 0)")
    r.add_argument("--study", type=int, default=None, help="only this study id (default: every subject in the zip)")
    s = sub.add_parser("simulate", help="record, export and analyse N virtual subjects; check the recovery")
    s.add_argument("--subjects", type=int, default=8, help="virtual subjects (default 8)")
    s.add_argument("--out", required=True, type=Path, help="directory for simulated.db, all.zip, report/")
    s.add_argument("--seed", type=int, default=None, help="seed of the subjects and their trials")
    s.add_argument("--definition", type=Path, default=None, help="study definition (default experiments/tiny.json)")
    s.add_argument("--generated", action="store_true",
                   help="draw each trial from the parameters instead of running it on the control loop (fast)")
    for q in (r, s):
        q.add_argument("-v", "--verbose", action="store_true", help="log progress to stderr")
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    a = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if a.verbose else logging.WARNING,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    if a.command == "report":
        from app.analysis.report import ExportError, build_report

        if not a.export.is_file():
            parser.error(f"--export {a.export}: no such file")
        try:
            files, numbers = build_report(a.export, a.out, seed=a.seed, study_id=a.study)
        except ExportError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT
        print(json.dumps({"html": str(files.html), "numbers_csv": str(files.numbers_csv),
                          "measures_csv": str(files.measures_csv), "numbers": len(numbers.rows),
                          "figures": len(files.figures)}, indent=1))
        return EXIT_OK
    from app.analysis.simulate import DEFAULT_DEFINITION, SimulationConfig, simulate

    if a.subjects < 3:
        parser.error(f"--subjects must be 3 or more (a paired test and the mixed model need them), got {a.subjects}")
    config = SimulationConfig(subjects=a.subjects, mode="generated" if a.generated else "loop")
    if a.seed is not None:
        config = dataclasses.replace(config, seed=a.seed)
    definition = a.definition or DEFAULT_DEFINITION
    if not definition.is_file():
        parser.error(f"--definition {definition}: no such file")
    _truth, found, _zip = simulate(a.out, config=config, definition_path=definition)
    ok = all(found.ratio_covered.values()) and found.learning_rate_ok
    print(json.dumps({"true_pedal_time_ratio": found.true_ratio, "mode": config.mode,
                      "pedal_time_ratio": {k: {"estimate": v[0], "ci": [v[1], v[2]]} for k, v in found.ratios.items()},
                      "ratio_ci_covers_truth": found.ratio_covered, "true_learning_rate": found.true_learning_rate,
                      "learning_rate": found.learning_rate, "learning_rate_ci": list(found.learning_rate_ci),
                      "learning_rate_tolerance": found.learning_rate_tolerance, "recovered": ok,
                      "report": str(a.out / "report" / "report.html")}, indent=1))
    return EXIT_OK if ok else EXIT_NOT_RECOVERED


if __name__ == "__main__":
    sys.exit(main())
