"""``aptlab map --init``: a draft channel map of a foreign MCAP file, to edit.

For each channel that is no topic of the log format it lists the numeric fields of its
first message, writes the channels of each trolley and wheel as one {i}/{side} pattern
and fills in what the names make sure of (a wrench on a per-wheel topic, a JointState of
the shaft, stroke, tie_rod, setpoint, a time stamp, units from suffixes such as _kN),
each guess explained in a comment; what it cannot guess stays commented out for you to
fill in. The draft loads as it is: aptlab inspect RUN.mcap --map MAP.toml.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from aptlab.errors import InputError


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "map", help="draft a channel map for a foreign MCAP file (ROS 2, a vendor's protobuf, JSON)",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--init", type=Path, required=True, metavar="RUN.mcap",
                        help="the foreign log to draft a map for")
    parser.add_argument("-o", "--output", type=Path, metavar="MAP.toml",
                        help="write the draft to this file (default: print it)")
    parser.add_argument("--force", action="store_true", help="overwrite an existing --output file")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from aptlab.logs.draftmap import draft_map

    out = args.output
    if out is not None and out.exists() and not args.force:
        raise InputError(f"{out}: exists; pass --force to overwrite it")
    if out is not None and out.exists() and args.init.exists() and out.samefile(args.init):
        raise InputError(f"{out}: is the log itself; expected another file for the map")
    text = draft_map(args.init)
    if out is None:
        sys.stdout.write(text)
        return 0
    out.write_text(text, encoding="utf-8")
    print(f"{out}: draft channel map of {args.init}; check it, fill in the entries left as comments, "
          f"then: aptlab inspect {args.init} --map {out}")
    return 0
