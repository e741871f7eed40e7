"""``aptlab import``: a facility's CSV export or ASAM MDF4 file as an aptlab log (MCAP).

The channel map's ``[[column]]`` entries say which column (MDF4: channel) feeds which
topic and field, in what unit; its ``[time]`` table names the time column
(docs/log-format.md, "Tables: CSV and MDF4"). Relative times are placed at the run's
start: ``--start``, else an MDF4 file's header start time (a CSV with relative times
needs ``--start``). The log carries the facility file, the ``aptlab.run`` record and an
``aptlab.import`` record naming the file and the map with their sha256.
"""

from __future__ import annotations

import argparse
import sys
from functools import partial
from pathlib import Path

from aptlab.errors import InputError


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "import", help="a CSV or MDF4 file into an MCAP log, through a channel map",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("path", type=Path, metavar="FILE", help="the CSV (.csv) or MDF4 (.mf4, .mdf) file")
    parser.add_argument("--map", type=Path, required=True, metavar="MAP.toml",
                        help="channel map with [[column]] entries and a [time] table")
    parser.add_argument("-o", "--output", type=Path, metavar="OUT.mcap",
                        help="the log to write (default: FILE with the suffix .mcap)")
    parser.add_argument("--facility", type=Path, metavar="F.toml",
                        help="the facility file the log carries (default: the reference facility)")
    parser.add_argument("--run-id", metavar="ID", help="the run's id (default: FILE's name without its suffix)")
    parser.add_argument("--start", type=_start, metavar="ISO",
                        help="the run's start, ISO 8601 (2026-12-11T00:00:00Z; UTC without a zone): where "
                             "relative times go (default: an MDF4 file's header start)")
    parser.add_argument("--force", action="store_true", help="overwrite OUT.mcap if it exists")
    parser.set_defaults(run=run)


def _start(text: str) -> int:
    from aptlab.logs.importing import iso_time_ns

    try:
        return iso_time_ns(text, "start time")
    except InputError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected an ISO 8601 time (2026-12-11T00:00:00Z)") from None


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from aptlab.logs.channelmap import load_channel_map
    from aptlab.logs.importing import import_file

    out = args.output if args.output is not None else args.path.with_suffix(".mcap")
    if out.exists() and not args.force:
        raise InputError(f"{out}: exists; pass --force to overwrite it (or -o another file)")
    progress = partial(tqdm, file=sys.stderr, leave=False, unit_scale=True) if sys.stderr.isatty() else None
    log = import_file(args.path, load_channel_map(args.map), out, facility=args.facility,
                      run_id=args.run_id, start=args.start, progress=progress)
    span = log.span_ns
    seconds = (span[1] - span[0]) * 1e-9 if span else 0.0
    print(f"{out}: run_id {log.run_id}, {len(log.topics)} topics, {log.n_samples():,} samples over "
          f"{seconds:.3f} s from {args.path.name} (map {log.channel_map['channel_map_name'] or args.map})")
    return 0
