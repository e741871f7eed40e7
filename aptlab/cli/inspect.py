"""``aptlab inspect``: what an MCAP log holds, what it lost and how good its data is.

Exit codes:

- 0: the file is clean (every record read and verified, nothing lost);
- 3: read with losses (damaged, truncated or with malformed messages: what could be
  recovered was, and the report says exactly what was lost);
- 4: unreadable (empty, not an MCAP file, an unsupported log-format version, or no
  sample of the log format in it: foreign topics that no channel map names);
- 2: bad usage, or the file cannot be opened (the CLI frame's code).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from aptlab.errors import LogFormatError

EXIT_CLEAN = 0
EXIT_LOSSES = 3
EXIT_UNREADABLE = 4

MAX_FINDINGS_SHOWN = 25


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "inspect", help="topics, metadata, salvage and data-quality report of an MCAP log",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("path", type=Path, metavar="RUN.mcap", help="the log to inspect")
    parser.add_argument("--map", type=Path, metavar="MAP.toml",
                        help="channel map that reads the file's foreign channels (docs/log-format.md, section 13)")
    parser.add_argument("--json", action="store_true",
                        help="print the whole report as JSON (times as integer ns)")
    parser.add_argument("--all-findings", action="store_true",
                        help=f"list every quality finding (default: the first {MAX_FINDINGS_SHOWN} "
                             "warnings and errors)")
    parser.set_defaults(run=run)


def inspect_report(log) -> dict:
    """The report ``aptlab inspect --json`` prints, as a dict."""
    q = log.quality
    topics = {}
    for name, top in sorted(log.topics.items()):
        stats = q.topics.get(name) if q is not None else None
        span = top.span_ns
        topics[name] = {
            "samples": len(top), "fields": list(top.fields),
            "start_ns": span[0] if span else None, "end_ns": span[1] if span else None,
            "duration_s": (span[1] - span[0]) * 1e-9 if span else 0.0,
            "rate_hz": stats.rate_hz if stats else None,
            "jitter_ns": stats.jitter_ns if stats else None,
            "gaps": stats.gaps if stats else 0,
            "lost_ns": stats.lost_ns if stats else 0,
        }
    return {
        "file": log.source,
        "metadata": log.metadata,
        "other_metadata": log.other_metadata,
        "attachments": {k: len(v) for k, v in log.attachments.items()},
        "facility_id": log.facility.facility_id if log.facility is not None else None,
        "topics": topics,
        "skipped_topics": log.skipped_topics,
        "mapped_topics": log.mapped_topics,
        "channel_map": log.channel_map,
        "salvage": log.salvage.to_dict() if log.salvage is not None else None,
        "quality": q.to_dict() if q is not None else None,
    }


def _format(log, report: dict, all_findings: bool) -> str:
    s = log.salvage
    lines = [f"{report['file']}: {s.file_size:,} bytes, written by {s.library or 'unknown'}"]
    md = report["metadata"]
    if md:
        lines.append("run: " + ", ".join(f"{k}={v}" for k, v in md.items()))
    else:
        lines.append("run: no aptlab.run metadata")
    for name, extra in report["other_metadata"].items():
        lines.append(f"metadata {name}: " + ", ".join(f"{k}={v}" for k, v in extra.items()))
    if report["attachments"]:
        lines.append("attachments: " + ", ".join(f"{k} ({n:,} B)" for k, n in report["attachments"].items())
                     + (f"; facility {report['facility_id']}" if report["facility_id"] else ""))
    lines.append("")
    lines.append(f"{'topic':40s} {'samples':>9s} {'span [s]':>9s} {'rate [Hz]':>10s} "
                 f"{'jitter [us]':>11s} {'gaps':>5s}")
    for name, t in report["topics"].items():
        rate = f"{t['rate_hz']:.2f}" if t["rate_hz"] else "-"
        jit = f"{t['jitter_ns'] / 1e3:.1f}" if t["jitter_ns"] is not None else "-"
        lines.append(f"{name:40s} {t['samples']:9d} {t['duration_s']:9.3f} {rate:>10s} {jit:>11s} "
                     f"{t['gaps']:5d}")
    if not report["topics"]:
        lines.append("(no topics of the aptlab log format)")
    if report["channel_map"]:
        lines.append(f"channel map {report['channel_map']['channel_map']} "
                     f"({report['channel_map']['channel_map_name'] or 'unnamed'}):")
    for name, targets in report["mapped_topics"].items():
        lines.append(f"mapped {name} -> {', '.join(targets)}")
    for name, why in report["skipped_topics"].items():
        lines.append(f"skipped {name}: {why}")
    lines.append("")
    state = "clean" if s.clean else ("truncated" if s.truncated else "damaged")
    lines.append(f"salvage: {state}; chunks {s.chunks_ok}/{s.chunks_total} verified"
                 + (f", {s.chunks_skipped} skipped" if s.chunks_skipped else "")
                 + f"; {s.messages_ok:,} messages"
                 + (f" ({s.unverified_messages:,} without CRC)" if s.unverified_messages else "")
                 + ("; summary used" if s.summary_used else "; no usable summary"))
    for r in s.lost:
        span = ("?" if r.start_ns is None else str(r.start_ns)) + ".." + \
               ("end" if r.end_ns is None else str(r.end_ns))
        lines.append(f"  lost {r.topic or 'all topics'} [{span}) ns: {r.reason}")
    for ev in s.events:
        lines.append(f"  note: {ev}")
    q = log.quality
    if q is not None:
        counts = {sev: sum(f.severity == sev for f in q.findings) for sev in ("error", "warning", "info")}
        lines.append("")
        lines.append(f"quality: {counts['error']} errors, {counts['warning']} warnings, "
                     f"{counts['info']} info")
        shown = [f for f in q.findings if all_findings or f.severity != "info"]
        for f in shown if all_findings else shown[:MAX_FINDINGS_SHOWN]:
            lines.append(f"  {f.severity:7s} {f.kind:18s} {f.message}")
        if not all_findings and len(shown) > MAX_FINDINGS_SHOWN:
            lines.append(f"  ... {len(shown) - MAX_FINDINGS_SHOWN} more (--all-findings)")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from aptlab.logs import read_run
    from aptlab.logs.channelmap import load_channel_map

    if not args.path.is_file():
        raise FileNotFoundError(2, "no such file", str(args.path))
    channel_map = load_channel_map(args.map) if args.map is not None else None
    try:
        log = read_run(args.path, channel_map=channel_map)
    except LogFormatError as exc:
        print(f"aptlab inspect: unreadable: {exc}", file=sys.stderr)
        if args.json:
            json.dump({"file": str(args.path), "error": str(exc), "exit_code": EXIT_UNREADABLE},
                      sys.stdout, indent=1)
            sys.stdout.write("\n")
        return EXIT_UNREADABLE
    code = EXIT_CLEAN if log.salvage.clean else EXIT_LOSSES
    if not any(len(t) for t in log.topics.values()):
        code = EXIT_UNREADABLE
        print(f"aptlab inspect: {args.path}: no sample of the log format"
              + ("" if not log.skipped_topics else f" ({len(log.skipped_topics)} topics skipped: "
                 f"{next(iter(log.skipped_topics.values()))}"
                 + ("; read foreign topics with --map" if channel_map is None else "") + ")"), file=sys.stderr)
    report = inspect_report(log)
    if args.json:
        report["exit_code"] = code
        json.dump(report, sys.stdout, indent=1, allow_nan=False)
        sys.stdout.write("\n")
    else:
        print(_format(log, report, args.all_findings))
    return code
