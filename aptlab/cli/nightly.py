"""``aptlab nightly``: process the day's new runs into the store.

Exit codes: 0 every file of INCOMING was processed (with or without losses, or
partially: without the stages a run lacked the signals for); 3 some runs failed, or
some files were not processed (no run file, no run in it; each is named with its
reason here, in `aptlab status` and in the report); 2 bad input, or the store is
being written by another nightly.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tqdm import tqdm

from aptlab.nightly import nightly, with_channel_map
from aptlab.pipeline import load_pipeline
from aptlab.store import skipped_stages_text

EXIT_SOME_FAILED = 3
LISTED = 20
"""Files not processed named here one a line; the rest are counted (the report and
``aptlab status`` name them all)."""


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("nightly", help="process every new run of a folder into a store",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("incoming", type=Path, metavar="INCOMING",
                        help="folder of the MCAP files, searched with its sub-folders ([ingest] patterns)")
    parser.add_argument("--store", type=Path, required=True, metavar="STORE", help="the results store folder")
    parser.add_argument("--pipeline", type=Path, metavar="FILE",
                        help="pipeline definition (default: built-in, as pipelines/nightly.toml)")
    parser.add_argument("--map", metavar="MAP.toml",
                        help="channel map for foreign logs and CSV/MDF4 exports (overrides [ingest] map)")
    parser.add_argument("--workers", type=int, metavar="N", help="local worker processes")
    parser.add_argument("--scheduler", metavar="tcp://host:8786", help="run on this Dask cluster")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    config = load_pipeline(args.pipeline)
    if args.map is not None:
        config = with_channel_map(config, args.map)
    if args.workers is not None and args.workers < 1:
        from aptlab.errors import InputError
        raise InputError(f"--workers {args.workers}: expected at least 1")
    bars = not args.no_progress and sys.stderr.isatty()
    progress = (lambda it, **kw: tqdm(it, file=sys.stderr, leave=False, **kw)) if bars else None
    summary = nightly(args.incoming, args.store, config, workers=args.workers,
                      scheduler=args.scheduler, progress=progress)
    print(f"{summary.found} runs found, {summary.already_done} already in the store, "
          f"{len(summary.processed)} processed ({len(summary.partial)} partial), {len(summary.failed)} failed; "
          f"{len(summary.skipped)} files not processed")
    for res in summary.failed:
        print(f"  failed: {res['source_path']}: {res['reason']}")
    for res in summary.partial:
        print(f"  partial: {res['source_path']}: {skipped_stages_text(res['skipped_stages'])}")
    for f in summary.skipped[:LISTED]:
        print(f"  not processed: {f.source_path}: {f.reason}")
    if len(summary.skipped) > LISTED:
        print(f"  ... and {len(summary.skipped) - LISTED} more files not processed (aptlab status names them)")
    for kind in sorted({p.kind for p in summary.pruned}):
        gone = [p for p in summary.pruned if p.kind == kind]
        print(f"retention: removed {len(gone)} {kind} files ({sum(p.size_bytes for p in gone) / 1e6:.1f} MB)")
    print(f"report: {summary.report}")
    return 0 if summary.ok else EXIT_SOME_FAILED
