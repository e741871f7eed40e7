"""``aptlab compare``: a run measured against the twin's prediction of it.

Per channel: NRMSE, the noise-free model NRMSE the ranking uses, correlation, bias, peak
ratio, DLC measured and modelled (wheel loads), PSD in bands; then the pavement stations
where the wheel loads disagree most. ``--out`` writes the tables (CSV) and overlay,
residual and PSD plots (PNG) of the worst channels.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from aptlab.nightly import with_channel_map
from aptlab.pipeline import load_pipeline, modelled_run


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("compare", help="measured against modelled loads, per channel",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("path", type=Path, metavar="RUN.mcap", help="the run's MCAP log")
    parser.add_argument("--pipeline", type=Path, metavar="FILE", help="pipeline definition ([twin] settings)")
    parser.add_argument("--map", type=Path, metavar="MAP.toml",
                        help="channel map for a foreign log or a CSV/MDF4 export (docs/log-format.md section 13)")
    parser.add_argument("--top", type=int, default=10, help="channels and stations listed (default 10)")
    parser.add_argument("--json", action="store_true", help="all channels and the worst stations as JSON")
    parser.add_argument("--out", type=Path, metavar="DIR", help="write CSV tables and PNG plots into DIR")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from aptlab.compare import compare_runs, write_plots

    config = load_pipeline(args.pipeline)
    if args.map is not None:
        config = with_channel_map(config, args.map)
    runlog, modelled, facility = modelled_run(args.path, config)
    cmp = compare_runs(runlog, modelled, facility)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        cmp.channels.to_csv(args.out / "channels.csv", index=False)
        cmp.stations.to_csv(args.out / "stations.csv", index=False)
        write_plots(runlog, modelled, cmp, args.out)
    if args.json:
        out = {"run": str(args.path), "channels": cmp.channels.replace({np.nan: None}).to_dict(orient="records"),
               "worst_stations": cmp.worst_stations(args.top).to_dict(orient="records")}
        json.dump(out, sys.stdout, indent=1, allow_nan=False)
        sys.stdout.write("\n")
        return 0
    cols = ["topic", "field", "model_nrmse", "nrmse", "correlation", "bias", "peak_ratio"]
    extra = [c for c in ("dlc_measured", "dlc_modelled") if c in cmp.channels]
    print(f"{args.path}: {len(cmp.channels)} channels measured against the twin; the largest disagreements:")
    print(cmp.worst(args.top)[cols + extra].to_string(index=False, float_format=lambda x: f"{x:.4g}"))
    if len(cmp.stations):
        print("\nstations where the wheel loads disagree most:")
        print(cmp.worst_stations(args.top).to_string(index=False, float_format=lambda x: f"{x:.4g}"))
    if args.out is not None:
        print(f"\ntables and plots in {args.out}/")
    return 0
