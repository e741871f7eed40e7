"""``aptlab evaluate``: fusion against the simulator's ground truth, wheel by wheel.

For a simulated run (it carries ``/truth/...`` topics): the fused contact forces'
RMS error as a share of the static wheel load (fz) or of the signal's RMS (fy, fx),
next to the baselines computed alike (the twin alone; the sensors alone: hub
transducers where fitted, else the stroke and tie-rod relations; the twin updated to
the run's strokes), the 2-sigma coverage (over the run and at the 5 % largest loads),
the error over the stated sigma and the NEES (all pooled over the wheels without hubs
too), the fitted damper, spring and tyre factors per trolley, and the filter's NIS
against its chi-square band and the innovations' whiteness. ``--hide-hubs 1,3`` withholds those
trolleys' hub transducers from the filter. ``--out DIR`` also writes the table
(``evaluation.csv``), everything ``--json`` prints (``evaluation.json``) and each
wheel's fz and fy error inside its 2-sigma band (``fz_N_error.png``, ``fy_N_error.png``)
into DIR.

Several runs: each as above, then each wheel over all of them (the samples pooled:
coverage, error and sigma RMS, NEES). A run holds one draw of its constants (the twin
update's factors), so one run's coverage is one draw too; the runs together say whether
the 2-sigma band holds what it states. ``--out DIR`` then writes each run's files into
``DIR/<run name>/`` and ``evaluation_over_runs.csv`` and the whole JSON into DIR. A run
that cannot be evaluated is named on stderr and left out; the exit code is then 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from tqdm import tqdm

from aptlab.errors import AptlabError, InputError
from aptlab.pipeline import evaluate_run, evaluation_over_runs, load_pipeline, pooled_without_hubs

EXIT_SOME_FAILED = 2
OVER_RUNS_COLUMNS = ["trolley", "side", "axis", "hub", "runs", "coverage_2sigma", "peak_coverage_2sigma",
                     "error_rms_N", "sigma_rms_N", "error_over_sigma", "nees"]


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("evaluate", help="fusion against the simulator's ground truth",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("paths", type=Path, nargs="+", metavar="RUN.mcap",
                        help="simulated runs (with truth topics); several are also taken together")
    parser.add_argument("--pipeline", type=Path, metavar="FILE", help="pipeline definition ([twin] settings)")
    parser.add_argument("--hide-hubs", default="", metavar="I,J", help="trolleys whose hubs the filter may not see")
    parser.add_argument("--json", action="store_true", help="the table and the consistency as JSON")
    parser.add_argument("--out", type=Path, metavar="DIR", help="write the table (CSV), the JSON and the error plots (PNG) into DIR")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    try:
        hide = tuple(int(x) for x in args.hide_hubs.split(",") if x.strip())
    except ValueError:
        raise InputError(f"--hide-hubs {args.hide_hubs!r}: expected trolley numbers like 1,3") from None
    config = load_pipeline(args.pipeline)
    if len(args.paths) == 1:
        path = args.paths[0]
        table, summary = evaluate_run(path, config, hide_hubs=hide, figures_dir=args.out)
        document = _document(path, table, summary)
        if args.out is not None:
            _write(args.out, table, document)
        if args.json:
            sys.stdout.write(json.dumps(document, indent=1, default=float) + "\n")
        else:
            _print_run(table, summary)
            if args.out is not None:
                print(f"\ntable, JSON and error plots in {args.out}/")
        return 0
    runs, failed, names = [], 0, set()
    bars = sys.stderr.isatty()
    for path in tqdm(args.paths, file=sys.stderr, desc="evaluate", unit="run", leave=False, disable=not bars):
        name = path.stem if path.stem not in names else f"{path.stem}-{len(names) + 1}"
        names.add(name)
        out = args.out / name if args.out is not None else None
        try:
            table, summary = evaluate_run(path, config, hide_hubs=hide, figures_dir=out)
        except (AptlabError, OSError) as exc:        # the others are still evaluated
            why = f"{exc.filename}: {exc.strerror or exc}" if isinstance(exc, OSError) and exc.filename else exc
            print(f"aptlab evaluate: error: {why}", file=sys.stderr)
            failed += 1
            continue
        document = _document(path, table, summary)
        if out is not None:
            _write(out, table, document)
        runs.append((path, table, summary, document))
    if not runs:
        return EXIT_SOME_FAILED
    over = evaluation_over_runs([table for _, table, _, _ in runs])
    document = {"runs": [doc for *_, doc in runs],
                "over_runs": {"wheels": over.to_dict(orient="records"), "pooled_without_hubs": pooled_without_hubs(over)}}
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        over.to_csv(args.out / "evaluation_over_runs.csv", index=False)
        (args.out / "evaluation.json").write_text(json.dumps(document, indent=1, default=float) + "\n")
    if args.json:
        sys.stdout.write(json.dumps(document, indent=1, default=float) + "\n")
    else:
        for path, table, summary, _ in runs:
            print(f"== {path}")
            _print_run(table, summary)
            print()
        print(f"== each wheel over the {len(runs)} runs (the samples pooled; a 2-sigma band that holds what "
              f"it states covers 0.95)")
        print(over[OVER_RUNS_COLUMNS].to_string(index=False, float_format=lambda x: f"{x:.3g}"))
        _print_pooled(pooled_without_hubs(over))
        if args.out is not None:
            print(f"\neach run's table, JSON and error plots in {args.out}/<run>/, the runs together in {args.out}/")
    return EXIT_SOME_FAILED if failed else 0


def _document(path: Path, table, summary: dict) -> dict:
    return {"run": str(path), "wheels": table.to_dict(orient="records"), **summary}


def _write(out: Path, table, document: dict) -> None:
    out.mkdir(parents=True, exist_ok=True)
    table.to_csv(out / "evaluation.csv", index=False)
    (out / "evaluation.json").write_text(json.dumps(document, indent=1, default=float) + "\n")


def _print_pooled(pooled: dict) -> None:
    if pooled:
        print("\nwheels without hub transducers, pooled: " + " | ".join(
            f"{axis} coverage {p['coverage_2sigma']:.3f} (peak loads {p['peak_coverage_2sigma']:.3f}), "
            f"error/sigma {p['error_over_sigma']:.2f}, NEES {p['nees']:.2f}" for axis, p in pooled.items()))


def _print_run(table, summary: dict) -> None:
    consistency, update = summary["consistency"], summary["twin_update"]
    print(table.to_string(index=False, float_format=lambda x: f"{x:.3g}"))
    if update and update["trolleys"]:
        print(f"\ntwin updated to the strokes ({update['simulations']} twin runs of {update['window_s']:.0f} s):")
        for f in update["trolleys"]:
            print(f"  trolley {f['trolley']}: damper x{f['damper_scale']:.3f}, spring x{f['spring_scale']:.3f}, "
                  f"tyre x{f['tyre_stiffness_scale']:.3f}; stroke residual "
                  f"{f['stroke_rms_before_m'] * 1e3:.3f} -> {f['stroke_rms_after_m'] * 1e3:.3f} mm; "
                  f"its twin's fy {f['left_fy_factor_sigma_N']:.1f} / {f['right_fy_factor_sigma_N']:.1f} N "
                  f"uncertain by these factors")
    _print_pooled(summary["pooled_without_hubs"])
    band = consistency["nis_band"]
    verdict = "within" if consistency["nis_ok"] else "OUTSIDE"
    print(f"\nNIS {consistency['nis_mean']:.3f} per measurement, {verdict} its 95% band "
          f"[{band[0]:.3f}, {band[1]:.3f}]")
    white = "white" if consistency["white"] else "NOT white"
    print(f"innovations {white}: largest lag-1 autocorrelation {consistency['innovation_lag1']:.3f} "
          f"(bound {consistency['whiteness_band']:.3f})")
