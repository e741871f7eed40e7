"""``aptlab status``: what a nightly store holds, the stages partial runs skipped, the files
of the incoming folder the last night did not process, and what retention removed."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from aptlab.store import Store, skipped_stages_text


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("status", help="the runs a nightly store has processed",
                                   description=__doc__)
    parser.add_argument("--store", type=Path, required=True, metavar="STORE", help="the results store folder")
    parser.add_argument("--json", action="store_true", help="the catalog as JSON: a row per run, and per file "
                        "not processed (status 'not_processed')")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    with Store.open(args.store, create=False) as store:
        cat = store.catalog()
        retention = store.retention_summary()
        pruned = store.pruned_kinds()
        skipped = store.skipped_files()
    cat["pruned"] = [", ".join(pruned.get(sha, [])) for sha in cat.content_sha256]
    cat["stages_skipped"] = [skipped_stages_text(s) for s in cat.skipped_stages_json]
    cols = ["run_id", "facility_id", "run_date", "status", "reason", "stages_skipped", "attempts",
            "software_version", "pruned"]
    if args.json:
        rows = cat[cols + ["content_sha256", "partition", "source_path"]].to_dict(orient="records")
        for row in rows:
            row["pruned"] = pruned.get(row["content_sha256"], [])
        rows += [{**{c: None for c in cols}, "status": "not_processed", "reason": f.reason, "pruned": [],
                  "content_sha256": f.content_sha256, "partition": None, "source_path": f.source_path,
                  "first_seen_ns": f.first_seen_ns} for f in skipped]
        json.dump(rows, sys.stdout, indent=1)
        sys.stdout.write("\n")
        return 0
    counts = cat.status.value_counts().to_dict()
    print(f"{args.store}: {len(cat)} runs (" + ", ".join(f"{v} {k}" for k, v in sorted(counts.items())) + ")")
    if len(cat):
        print(cat[cols].fillna("").to_string(index=False))
    if skipped:
        print(f"{len(skipped)} files not processed by the last night over their folder:")
    for f in skipped:
        since = time.strftime("%Y-%m-%d", time.gmtime(f.first_seen_ns / 1e9))
        print(f"  {f.source_path}: {f.reason} (since {since})")
    for r in retention.itertuples():
        last = (f", last on {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime(r.last_removed_ns / 1e9))}"
                if r.removed else "")
        print(f"retention: {r.kind} files: {r.kept} kept ({r.kept_bytes / 1e6:.1f} MB), "
              f"{r.removed} removed ({r.removed_bytes / 1e6:.1f} MB{last})")
    return 0
