"""``aptlab replay``: one run as a Rerun recording (.rrd).

The whole run goes in as a min/max envelope (every peak kept); ``--from``/``--to``
add full-rate detail for a window, ``--full-rate`` for the whole run.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

from aptlab.errors import InputError
from aptlab.nightly import with_channel_map
from aptlab.pipeline import load_pipeline, replay


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("replay", help="turn one run into a Rerun recording",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("path", type=Path, metavar="RUN.mcap", help="the run's MCAP log")
    parser.add_argument("-o", "--output", type=Path, metavar="RUN.rrd", help="default: RUN.rrd beside the log")
    parser.add_argument("--from", dest="start_s", type=float, metavar="S",
                        help="full-rate window from S seconds after the start of the run")
    parser.add_argument("--to", dest="end_s", type=float, metavar="S", help="full-rate window up to S seconds")
    parser.add_argument("--full-rate", action="store_true", help="the whole run at full rate")
    parser.add_argument("--pipeline", type=Path, metavar="FILE", help="pipeline definition (damage, recording)")
    parser.add_argument("--map", type=Path, metavar="MAP.toml",
                        help="channel map for a foreign log or a CSV/MDF4 export (docs/log-format.md section 13)")
    parser.add_argument("--spawn", action="store_true", help="open the recording in the Rerun viewer")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    if (args.start_s is not None or args.end_s is not None) and args.full_rate:
        raise InputError("--from/--to and --full-rate exclude each other")
    for name in ("start_s", "end_s"):
        value = getattr(args, name)
        if value is not None and value < 0:
            raise InputError(f"--{name[:-2].replace('start', 'from').replace('end', 'to')} {value}: "
                             f"expected seconds >= 0")
    out = args.output or args.path.with_suffix(".rrd")
    config = load_pipeline(args.pipeline)
    if args.map is not None:
        config = with_channel_map(config, args.map)
    info = replay(args.path, out, config, start_s=args.start_s, end_s=args.end_s, full_rate=args.full_rate)
    print(f"{info.path}: {info.size_bytes / 1e6:.1f} MB, {len(info.rows)} entities, "
          f"{sum(info.rows.values())} rows")
    if args.spawn:
        subprocess.Popen([str(Path(sys.executable).with_name("rerun")), str(info.path)])
    return 0
