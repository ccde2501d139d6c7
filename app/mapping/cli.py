"""Command line of the mapping package: `python -m app.mapping {fit,evaluate,apply,synth,report}`.

Researchers fit, apply and evaluate every Chapter 4 method on CSV recordings (also ones made by other
tools), synthesize subjects, and regenerate the Chapter 4 comparison. Bad input ends with a message
naming the file, row and column, and exit code 2; never a traceback.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from pathlib import Path

from app.mapping.accuracy import AccuracyTable
from app.mapping.directions import DIAGONAL_DIRECTIONS, SINGLE_DIRECTIONS
from app.mapping.fit import FitConfig, FitError, evaluate_mapping, fit_mapping
from app.mapping.model import LEGACY_METHOD_NAMES, METHODS, FittedMapping, ModelError
from app.mapping.recordings import RecordingError, read_recording, write_commands, write_recording
from app.mapping.zero import ZeroRegionConfig

logger = logging.getLogger(__name__)

EXIT_BAD_INPUT = 2


def _pct(v: float) -> str:
    return "undefined" if math.isnan(v) else f"{100.0 * v:5.1f}%"


def format_table(table: AccuracyTable, *, title: str = "") -> str:
    """Plain-text accuracy table: per direction P_c/P_t summed over subjects, mean and spread."""
    lines = [title] if title else []
    lines.append(f"{'direction':<10} {'P_c':>7} {'P_t':>7} {'accuracy':>10} {'sd(subj)':>9} {'subjects':>8}")
    for d in table.directions:
        pc = sum(table.counts.get((s, d), (0, 0))[0] for s in table.subjects)
        pt = sum(table.counts.get((s, d), (0, 0))[1] for s in table.subjects)
        defined = sum(1 for s in table.subjects if not math.isnan(table.accuracy(s, d)))
        sd = table.direction_std(d)
        lines.append(f"{d:<10} {pc:>7} {pt:>7} {_pct(table.direction_mean(d)):>10} "
                     f"{'' if math.isnan(sd) else f'{100 * sd:.1f}':>9} {defined:>3}/{len(table.subjects):<4}")
    sdd = table.std_over_directions()
    sds = table.std_over_subjects()
    lines.append(f"{'total':<10} {'':>7} {'':>7} {_pct(table.total()):>10}   "
                 f"sd over directions {'n/a' if math.isnan(sdd) else f'{100 * sdd:.1f}'}, "
                 f"over subjects {'n/a' if math.isnan(sds) else f'{100 * sds:.1f}'} (ddof=1)")
    return "\n".join(lines)


def _zero_config(args: argparse.Namespace) -> ZeroRegionConfig:
    return ZeroRegionConfig(source=args.zero_source, measure=args.zero_measure, percentile=args.percentile,
                            margin=args.margin)


def _cmd_fit(args: argparse.Namespace) -> int:
    rec = read_recording(args.train)
    cfg = FitConfig(seed=args.seed, zero=_zero_config(args), n_neighbors=args.neighbors)
    try:
        model = fit_mapping(rec, args.method, config=cfg)
    except FitError as exc:
        raise FitError(f"{args.train}: {exc}") from None
    model.training["source"] = str(args.train)
    model.save(args.out)
    z = model.zero
    print(f"fitted {model.method} on {len(rec)} rows of {args.train} -> {args.out}")
    print("zero regions (" + ", ".join(f"{k}={v}" for k, v in vars(z.config).items()) + "):")
    for name, lo, hi in zip(("Fx", "Fy", "Fz", "M"), z.lo, z.hi, strict=True):
        print(f"  {name:<2} [{lo:+.4g}, {hi:+.4g}]")
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    model = FittedMapping.load(args.model)
    rec = read_recording(args.test)
    tables: dict[str, AccuracyTable] = {}
    present = set(rec.direction.tolist())
    singles = [d for d in SINGLE_DIRECTIONS if d in present]
    diagonals = [d for d in DIAGONAL_DIRECTIONS if d in present]
    if singles:
        tables["single"] = evaluate_mapping(model, rec, include=singles)
    if diagonals:
        tables["diagonal"] = evaluate_mapping(model, rec, include=diagonals)
    if not tables:
        print(f"{args.test}: no single or diagonal trials to evaluate (only REST?)", file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.json:
        print(json.dumps({"model": str(args.model), "method": model.method, "test": str(args.test),
                          **{k: t.to_dict() for k, t in tables.items()}}, indent=1))
    else:
        for name, t in tables.items():
            print(format_table(t, title=f"{model.method} on {args.test}: {name} directions (Tables 5/6)"))
            print()
    return 0


def _cmd_apply(args: argparse.Namespace) -> int:
    model = FittedMapping.load(args.model)
    rec = read_recording(args.input)
    commands = model.command(rec.forces) if args.after_zero else model.apply(rec.forces)
    write_commands(args.out, rec, commands)
    print(f"wrote {len(rec)} commands ({model.method}, {'after' if args.after_zero else 'before'} zero "
          f"regions) to {args.out}")
    return 0


def _cmd_synth(args: argparse.Namespace) -> int:
    from app.mapping.synthetic import PopulationConfig, SyntheticSubject, write_wrench_script

    sets = {"single": SINGLE_DIRECTIONS, "diagonal": DIAGONAL_DIRECTIONS,
            "all": SINGLE_DIRECTIONS + DIAGONAL_DIRECTIONS}
    subject = SyntheticSubject.from_seed(args.seed, name=args.name, config=PopulationConfig(rate_hz=args.rate),
                                         coupling_scale=args.coupling_scale)
    rec, session = subject.record(sets[args.set], reps=args.reps, session_seed=args.session)
    write_recording(args.out, rec)
    print(f"wrote {len(rec)} rows of synthetic subject {subject.name} ({args.set}, {args.rate:g} Hz) "
          f"to {args.out}")
    if args.wrench_script:
        write_wrench_script(args.wrench_script, session)
        print(f"wrote the virtual pedal's wrench script (t,fx,fy,m,pitch) to {args.wrench_script}")
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from app.mapping.report import run_report

    result = run_report(n_subjects=args.subjects, seed=args.seed, out_dir=Path(args.out), rate_hz=args.rate,
                        zero=_zero_config(args))
    print(result.summary_text())
    print(f"tables, charts and report.md in {args.out}")
    return 0


def _zero_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--zero-source", choices=("noise", "rest"), default="noise",
                   help="zero-region band from rest + other axes' trials (report) or rest only")
    p.add_argument("--zero-measure", choices=("minmax", "percentile"), default="minmax")
    p.add_argument("--percentile", type=float, default=99.0, help="with --zero-measure percentile")
    p.add_argument("--margin", type=float, default=1.0, help="multiplier on the zero-region band")


def _method(name: str) -> str:
    """--method: the study definition's spelling; an old hyphenated one still works, with a warning."""
    new = LEGACY_METHOD_NAMES.get(name)
    if new is None:
        return name  # a known name, or an unknown one argparse refuses with the list of choices
    print(f"warning: --method {name} is deprecated; use --method {new} (the study definition's name)",
          file=sys.stderr)
    return new


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m app.mapping", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)

    fit = sub.add_parser("fit", help="fit a mapping on a labelled calibration recording")
    fit.add_argument("--train", required=True, help="labelled recording CSV (subject,direction,rep,t,F1..F8)")
    fit.add_argument("--method", required=True, type=_method, choices=METHODS)
    fit.add_argument("--out", required=True, help="model file to write (JSON)")
    fit.add_argument("--seed", type=int, default=0, help="FastICA random_state (default 0)")
    _zero_options(fit)
    fit.add_argument("--neighbors", type=int, default=5, help="kNN: neighbours voting")
    fit.set_defaults(func=_cmd_fit)

    ev = sub.add_parser("evaluate", help="direction accuracy (Tables 5 and 6) of a model on a recording")
    ev.add_argument("--model", required=True)
    ev.add_argument("--test", required=True)
    ev.add_argument("--json", action="store_true", help="print JSON instead of a table")
    ev.set_defaults(func=_cmd_evaluate)

    ap = sub.add_parser("apply", help="write the command per row: subject,direction,rep,t,Fx,Fy,Fz,M")
    ap.add_argument("--model", required=True)
    ap.add_argument("--input", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--after-zero", action="store_true", help="apply the zero regions too")
    ap.set_defaults(func=_cmd_apply)

    sy = sub.add_parser("synth", help="write a synthetic subject's labelled recording")
    sy.add_argument("--seed", type=int, required=True, help="draws the subject (same seed, same person)")
    sy.add_argument("--out", required=True)
    sy.add_argument("--set", choices=("single", "diagonal", "all"), default="all")
    sy.add_argument("--session", type=int, default=0, help="session seed: fresh movements of the same subject")
    sy.add_argument("--reps", type=int, default=3)
    sy.add_argument("--rate", type=float, default=50.0, help="sample rate, Hz (report: 50)")
    sy.add_argument("--name", default=None, help="subject id in the CSV (default syn<seed>)")
    sy.add_argument("--coupling-scale", type=float, default=1.0,
                    help="scale of the lateral-torsion and forward-pitch leaks")
    sy.add_argument("--wrench-script", default=None, help="also write the virtual pedal's t,fx,fy,m,pitch CSV")
    sy.set_defaults(func=_cmd_synth)

    rp = sub.add_parser("report", help="the Chapter 4 comparison on synthetic subjects")
    rp.add_argument("--subjects", type=int, default=10)
    rp.add_argument("--seed", type=int, default=0)
    rp.add_argument("--out", required=True, help="output directory")
    rp.add_argument("--rate", type=float, default=50.0)
    _zero_options(rp)
    rp.set_defaults(func=_cmd_report)
    return parser


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except (RecordingError, ModelError, FitError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except ValueError as exc:  # bad option values (e.g. a margin <= 0)
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:
        print(f"error: {exc.filename or ''}: {exc.strerror}", file=sys.stderr)
        return EXIT_BAD_INPUT
