"""``aptlab damage``: passes, ESAL per station, load spectra and rainflow of a test run."""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from aptlab import damage as dm
from aptlab.damage.figures import write_esal_figures, write_spectrum_figure
from aptlab.errors import InputError
from aptlab.pipeline.config import DamageSettings
from aptlab.units import INCH, KN

log = logging.getLogger(__name__)

SOURCES = tuple(dm.SOURCE_TOPICS)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "damage", help="pavement damage of a run: passes, ESAL per station, load spectra",
        description=__doc__)
    parser.add_argument("path", type=Path, metavar="RUN.mcap", nargs="?", help="the run's MCAP log")
    parser.add_argument("--map", type=Path, metavar="MAP.toml",
                        help="channel map for a foreign log or a CSV/MDF4 export (docs/log-format.md section 13)")
    parser.add_argument("--store", type=Path, metavar="STORE",
                        help="instead of one run: the cumulative damage of every run in a nightly store")
    parser.add_argument("--facility", type=Path, metavar="FILE",
                        help="facility TOML (default: the one attached to the run, else the "
                             "shipped reference facility)")
    parser.add_argument("--source", choices=SOURCES, default="hub",
                        help="whose wheel forces: hub transducers (default), the twin's contact "
                             "forces (the twin is run on the log's setpoints and road), fused "
                             "contact forces, or the simulator's truth")
    parser.add_argument("--method", choices=dm.METHODS, default="power",
                        help="load equivalency (default: power law)")
    parser.add_argument("--n", type=float, default=4.0, help="power-law exponent (default 4)")
    parser.add_argument("--reference-kN", type=float, default=dm.STANDARD_AXLE_N / KN,
                        help="power-law reference single axle [kN] (default 80)")
    parser.add_argument("--sn", type=float, help="structural number (aashto-flexible; default 5)")
    parser.add_argument("--pt", type=float, help="terminal serviceability (AASHTO; default 2.5)")
    parser.add_argument("--d-in", type=float, help="slab thickness [in] (aashto-rigid; default the "
                        f"pipeline file's, {DamageSettings().slab_thickness_in:g})")
    parser.add_argument("--axle", choices=tuple(dm.AXLE_CODES), default="single",
                        help="AASHTO axle code (default single)")
    parser.add_argument("--tyre-factor", type=float, default=1.0,
                        help="damage of the facility's tyres relative to duals (default 1; "
                             "literature 1.0-3.5 for wide-base singles)")
    parser.add_argument("--min-speed-mps", type=float, default=0.5,
                        help="creep threshold at the trolley radius [m/s] (default 0.5)")
    parser.add_argument("--sn-exponent", type=float, default=4.0, metavar="M",
                        help="S-N exponent of the rainflow Miner's sum (default 4)")
    parser.add_argument("--top", type=int, default=5, help="stations listed (default 5)")
    parser.add_argument("--json", action="store_true",
                        help="print the summary as JSON (SI, unit-suffixed keys) instead of tables")
    parser.add_argument("--out", type=Path, metavar="DIR",
                        help="write Parquet and CSV tables and PNG plots into DIR")
    parser.set_defaults(run=run)


def equivalency_from_args(args: argparse.Namespace) -> dm.LoadEquivalency:
    """The load equivalency the options ask for; InputError for options of another method."""
    if args.method != "aashto-flexible" and args.sn is not None:
        raise InputError("--sn applies to --method aashto-flexible")
    if args.method != "aashto-rigid" and args.d_in is not None:
        raise InputError("--d-in applies to --method aashto-rigid")
    if args.method == "power" and args.pt is not None:
        raise InputError("--pt applies to the AASHTO methods")
    if not (math.isfinite(args.reference_kN) and args.reference_kN > 0):
        raise InputError(f"--reference-kN {args.reference_kN}: expected a load > 0 kN")
    kw: dict[str, Any] = dict(method=args.method, n=args.n, reference_N=args.reference_kN * KN,
                              axle=args.axle, tyre_factor=args.tyre_factor)
    if args.sn is not None:
        kw["sn"] = args.sn
    if args.pt is not None:
        kw["pt"] = args.pt
    if args.method == "aashto-rigid":
        d_in = DamageSettings().slab_thickness_in if args.d_in is None else args.d_in
        if not (math.isfinite(d_in) and d_in > 0):
            raise InputError(f"--d-in {d_in}: expected a slab thickness > 0 in")
        kw["slab_thickness_m"] = d_in * INCH      # inches only at the command line
    return dm.LoadEquivalency(**kw)


def _stored(store_path: Path, equivalency: dm.LoadEquivalency) -> tuple[dm.DamageResult, str]:
    """The cumulative damage of a store, re-evaluated with the command's load equivalency."""
    from aptlab.store import stored_damage
    from aptlab.store import Store

    with Store.open(store_path, create=False) as store:
        result = stored_damage(store)
        facilities = sorted({r.facility_id for r in store.runs()})
    if result is None:
        raise InputError(f"{store_path}: the store holds no processed run yet")
    return result.with_equivalency(equivalency), ",".join(facilities)


def run(args: argparse.Namespace) -> int:
    from aptlab.facility import load_facility
    from aptlab.pipeline.models import ingest

    equivalency = equivalency_from_args(args)
    if args.top < 0:
        raise InputError(f"--top {args.top}: expected a count >= 0")
    if (args.path is None) == (args.store is None):
        raise InputError("give either a run (RUN.mcap) or --store STORE, not both or neither")
    if args.store is not None:
        result, facility_id = _stored(args.store, equivalency)
    else:
        runlog = ingest(args.path, str(args.map) if args.map is not None else "")
        facility = (load_facility(args.facility) if args.facility is not None
                    else runlog.facility or load_facility())
        if args.source == "twin":
            from aptlab.pipeline import PipelineConfig, run_twin

            runlog = run_twin(runlog, facility, PipelineConfig())
        result = dm.damage_from_runlog(runlog, facility, source=args.source, equivalency=equivalency,
                                       min_speed_mps=args.min_speed_mps)
        facility_id = facility.facility_id
    summary = result.summary(top=args.top)
    summary["run"] = str(args.path or args.store)
    summary["facility_id"] = facility_id
    summary["rainflow"] = result.rainflow_table(m=args.sn_exponent).to_dict(orient="records")
    summary["sn_exponent"] = args.sn_exponent
    if args.out is not None:
        paths = write_outputs(result, args.out, m=args.sn_exponent)
        summary["outputs"] = [str(p) for p in paths]
        log.info("wrote %d files into %s", len(paths), args.out)
    if args.json:
        json.dump(_plain(summary), sys.stdout, indent=2, allow_nan=False)
        sys.stdout.write("\n")
    else:
        print(format_summary(summary))
        if args.out is not None:
            print(f"\ntables (Parquet + CSV) and plots (PNG) in {args.out}/")
    return 0


def _plain(value: Any) -> Any:
    """JSON-ready: numpy scalars to Python, NaN and inf to None."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def format_summary(s: dict[str, Any]) -> str:
    """The summary as the text tables ``aptlab damage`` prints."""
    rep = s["report"]
    runs = s["runs"]
    what = (f"run {runs[0]}" if len(runs) == 1 else
            f"{len(runs)} runs of {s['run']}" if runs else f"run {s['run']}")
    lines = [f"{what}: wheel forces from {s['source']!r}, "
             f"{s['n_stations']} stations, LEF {s['equivalency']}",
             f"static axle load {s['static_axle_load_N'] / KN:.1f} kN; "
             f"{rep['duration_ns'] / 1e9:.1f} s recorded, {rep['moving_ns'] / 1e9:.1f} s moving",
             "",
             f"per station ({s['n_stations']} stations): mean and largest",
             f"{'path':<6} {'passes':>8} {'max':>5} {'ESAL dyn':>10} {'max':>10} {'at station':>10} "
             f"{'ESAL static':>11} {'ratio':>7}"]
    for row in s.get("per_station", []):
        lines.append(f"{row['path']:<6} {row['passes_mean']:>8.2f} {row['passes_max']:>5d} "
                     f"{row['esal_dynamic_mean']:>10.4g} {row['esal_dynamic_max']:>10.4g} "
                     f"{row['esal_dynamic_max_station']:>10d} {row['esal_static_mean']:>11.4g} "
                     f"{_f(row['esal_ratio_mean'], '7.4f')}")
    lines += ["", "totals (all stations):",
              f"{'path':<6} {'passes':>8} {'ESAL dyn':>12} {'ESAL static':>12} {'ratio':>7} "
              f"{'DLC':>7} {'mean kN':>8} {'peak kN':>8}"]
    for row in s["totals"]:
        lines.append(f"{row['path']:<6} {row['passes']:>8d} {row['esal_dynamic']:>12.4g} "
                     f"{row['esal_static']:>12.4g} {_f(row['esal_ratio'], '7.4f')} "
                     f"{_f(row['dlc'], '7.4f')} {_f(row['load_mean_N'] / KN, '8.2f')} "
                     f"{_f(row['load_max_N'] / KN, '8.2f')}")
    not_counted = {k: rep[k] for k in dm.REPORT_COUNTS if k != "passes" and rep[k]}
    lines.append("")
    lines.append("not counted as passes: " + (", ".join(f"{k.replace('_', ' ')} {v}"
                                                       for k, v in not_counted.items()) or "none"))
    lines.append(f"stops {rep['stops']} ({rep['stopped_ns'] / 1e9:.1f} s), reversals "
                 f"{rep['reversals']} ({rep['reverse_ns'] / 1e9:.1f} s), creeping "
                 f"{rep['creep_ns'] / 1e9:.1f} s, gaps {rep['gap_ns'] / 1e9:.1f} s, "
                 f"excluded {rep['excluded_ns'] / 1e9:.1f} s")
    if s["top_stations"]:
        lines += ["", "most damaged stations (axle):",
                  f"{'station':>7} {'passes':>7} {'ESAL dyn':>12} {'ratio':>7} {'DLC':>7} "
                  f"{'peak kN':>8}"]
        for row in s["top_stations"]:
            lines.append(f"{row['station']:>7d} {row['passes']:>7d} {row['esal_dynamic']:>12.4g} "
                         f"{_f(row['esal_ratio'], '7.4f')} {_f(row['dlc'], '7.4f')} "
                         f"{_f(row['load_max_N'] / KN, '8.2f')}")
    if s.get("rainflow"):
        lines += ["", f"rainflow (ASTM E1049-85), Miner's sum with S-N exponent "
                      f"{s['sn_exponent']:g}, reference range = static wheel load:",
                  f"{'trolley':>7} {'path':<6} {'cycles':>8} {'max range kN':>13} "
                  f"{'Miner sum':>11} {'eq. range kN':>13}"]
        for row in s["rainflow"]:
            cycles = row["full_cycles"] + 0.5 * row["half_cycles"]
            lines.append(f"{row['trolley']:>7d} {row['path']:<6} {cycles:>8.1f} "
                         f"{_f(row['max_range_N'] / KN, '13.2f')} {row['miner_sum']:>11.4g} "
                         f"{_f(row['equivalent_range_N'] / KN, '13.2f')}")
    return "\n".join(lines)


def _f(value: float, spec: str) -> str:
    width = int(spec.split(".")[0])
    return f"{'-':>{width}}" if value is None or not math.isfinite(value) else format(value, spec)


def write_outputs(result: dm.DamageResult, out: Path, m: float = 4.0) -> list[Path]:
    """Tables as Parquet and CSV, plots as PNG, into ``out`` (created)."""
    out.mkdir(parents=True, exist_ok=True)
    tables = {
        "stations": result.station_table(),
        "totals": result.totals(),
        "passes": result.pass_table(),
        "spectrum_mepdg_single_axle": result.load_spectrum_mepdg(),
        "spectrum_axle_1kN": result.load_spectrum_kN("axle"),
        "spectrum_wheel_1kN": result.load_spectrum_kN("wheel"),
        "spectrum_lateral_1kN": result.lateral_spectrum(),
        "rainflow": result.rainflow_table(m=m),
        "rainflow_histogram_1kN": result.rainflow_histogram(),
    }
    paths: list[Path] = []
    for name, df in tables.items():
        for suffix, write in ((".parquet", lambda p, d=df: d.to_parquet(p, index=False)),
                              (".csv", lambda p, d=df: d.to_csv(p, index=False))):
            path = out / f"{name}{suffix}"
            write(path)
            paths.append(path)
    report = out / "report.json"
    report.write_text(json.dumps(_plain(result.summary()), indent=2, allow_nan=False) + "\n")
    paths.append(report)
    paths += write_esal_figures(result, tables["stations"], out)
    paths.append(write_spectrum_figure(result, tables["spectrum_axle_1kN"],
                                       tables["spectrum_mepdg_single_axle"], out))
    return paths
