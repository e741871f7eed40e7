"""``aptlab status``: what a nightly store holds, and what retention removed from it."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from aptlab.store import Store


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("status", help="the runs a nightly store has processed",
                                   description=__doc__)
    parser.add_argument("--store", type=Path, required=True, metavar="STORE", help="the results store folder")
    parser.add_argument("--json", action="store_true", help="the catalog as JSON")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    with Store.open(args.store, create=False) as store:
        cat = store.catalog()
        retention = store.retention_summary()
        pruned = store.pruned_kinds()
    cat["pruned"] = [", ".join(pruned.get(sha, [])) for sha in cat.content_sha256]
    cols = ["run_id", "facility_id", "run_date", "status", "reason", "attempts", "software_version", "pruned"]
    if args.json:
        rows = cat[cols + ["content_sha256", "partition"]].to_dict(orient="records")
        for row in rows:
            row["pruned"] = pruned.get(row["content_sha256"], [])
        json.dump(rows, sys.stdout, indent=1)
        sys.stdout.write("\n")
        return 0
    counts = cat.status.value_counts().to_dict()
    print(f"{args.store}: {len(cat)} runs (" + ", ".join(f"{v} {k}" for k, v in sorted(counts.items())) + ")")
    if len(cat):
        print(cat[cols].fillna("").to_string(index=False))
    for r in retention.itertuples():
        last = (f", last on {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime(r.last_removed_ns / 1e9))}"
                if r.removed else "")
        print(f"retention: {r.kind} files: {r.kept} kept ({r.kept_bytes / 1e6:.1f} MB), "
              f"{r.removed} removed ({r.removed_bytes / 1e6:.1f} MB{last})")
    return 0
