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
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from aptlab.errors import InputError
from aptlab.pipeline import evaluate_run, load_pipeline


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("evaluate", help="fusion against the simulator's ground truth",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("path", type=Path, metavar="RUN.mcap", help="a simulated run (with truth topics)")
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
    table, summary = evaluate_run(args.path, load_pipeline(args.pipeline), hide_hubs=hide, figures_dir=args.out)
    consistency, update = summary["consistency"], summary["twin_update"]
    document = json.dumps({"run": str(args.path), "wheels": table.to_dict(orient="records"), **summary},
                          indent=1, default=float) + "\n"
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        table.to_csv(args.out / "evaluation.csv", index=False)
        (args.out / "evaluation.json").write_text(document)
    if args.json:
        sys.stdout.write(document)
        return 0
    print(table.to_string(index=False, float_format=lambda x: f"{x:.3g}"))
    if update and update["trolleys"]:
        print(f"\ntwin updated to the strokes ({update['simulations']} twin runs of {update['window_s']:.0f} s):")
        for f in update["trolleys"]:
            print(f"  trolley {f['trolley']}: damper x{f['damper_scale']:.3f}, spring x{f['spring_scale']:.3f}, "
                  f"tyre x{f['tyre_stiffness_scale']:.3f}; stroke residual "
                  f"{f['stroke_rms_before_m'] * 1e3:.3f} -> {f['stroke_rms_after_m'] * 1e3:.3f} mm; "
                  f"its twin's fy {f['left_fy_factor_sigma_N']:.1f} / {f['right_fy_factor_sigma_N']:.1f} N "
                  f"uncertain by these factors")
    pooled = summary["pooled_without_hubs"]
    if pooled:
        print("\nwheels without hub transducers, pooled: " + " | ".join(
            f"{axis} coverage {p['coverage_2sigma']:.3f} (peak loads {p['peak_coverage_2sigma']:.3f}), "
            f"error/sigma {p['error_over_sigma']:.2f}, NEES {p['nees']:.2f}" for axis, p in pooled.items()))
    band = consistency["nis_band"]
    verdict = "within" if consistency["nis_ok"] else "OUTSIDE"
    print(f"\nNIS {consistency['nis_mean']:.3f} per measurement, {verdict} its 95% band "
          f"[{band[0]:.3f}, {band[1]:.3f}]")
    white = "white" if consistency["white"] else "NOT white"
    print(f"innovations {white}: largest lag-1 autocorrelation {consistency['innovation_lag1']:.3f} "
          f"(bound {consistency['whiteness_band']:.3f})")
    if args.out is not None:
        print(f"\ntable, JSON and error plots in {args.out}/")
    return 0
