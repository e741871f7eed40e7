"""Ingest throughput: aptlab's reader against the mcap library's raw message iteration.

Writes two files with aptlab's writer into a temporary folder:

- a full-sensor block file (protobuf blocks, zstd chunks, aptlab's default 4 MiB
  chunks): the shaft, four trolleys with hub transducers on both wheels, tie rods,
  suspension strokes, at 1 kHz; the same data again in 1 MiB chunks (the mcap library's
  default), for information: smaller chunks cost aptlab more per byte;
- a per-sample JSON file (one message per sample, as a generic DAQ bridge writes);
- a ROS 2 file (CDR ``WrenchStamped``, ``AccelStamped``, ``JointState``,
  ``Float64MultiArray`` under a DAQ's own topic names, written with ``mcap-ros2-support``
  by ``tests/foreign_logs.py``), read through its channel map.

Then, each in a fresh process (so peak memory is the reader's own), times
``aptlab.logs.read_run`` (full decode into int64/float64 arrays, CRCs checked) and the
mcap library's raw iteration over the same file (``StreamReader.records`` and
``make_reader().iter_messages()``, touching each message's bytes, no decode, no CRC
check), best of ``--repeat`` interleaved rounds. Prints samples/s, the ratio of aptlab's
time to the faster raw iteration, and peak RSS above the interpreter's baseline next to
the decoded size.

For the ROS 2 file the baseline is the library's own decode loop
(``make_reader(decoder_factories=[mcap_ros2 DecoderFactory]).iter_decoded_messages()``),
which decodes every message as aptlab's reader does before it maps the fields.

Targets: block layout >= 5 M samples/s and <= 1.5x the raw iteration time;
per-sample JSON <= 3x the raw iteration time; memory <= about 2x the decoded size;
ROS 2 through a channel map at >= 0.5x the speed of the library's decode loop.

Usage: ``python benchmarks/ingest.py [--seconds 120] [--json-seconds 20] [--ros2-seconds 10] [--repeat 3]``
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _vmhwm_kb() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    return 0


def _vmrss_kb() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return 0


def child(mode: str, path: str) -> None:
    """One measurement; prints a JSON line."""
    import mcap.reader
    import mcap.stream_reader
    import zstandard  # noqa: F401  (import cost outside the timing)

    from aptlab.logs import read_run

    baseline = _vmrss_kb()
    t0 = time.perf_counter()
    samples = messages = 0
    decoded_bytes = 0
    if mode == "aptlab":
        log = read_run(path, quality=False)
        samples = log.n_samples()
        decoded_bytes = sum(t.t_ns.nbytes + sum(v.nbytes for v in t.fields.values())
                            for t in log.topics.values())
        assert log.salvage.clean
    elif mode == "aptlab+quality":
        log = read_run(path, quality=True)
        samples = log.n_samples()
    elif mode == "aptlab+map":
        from aptlab.logs.channelmap import load_channel_map

        log = read_run(path, quality=False, channel_map=load_channel_map(Path(path).with_suffix(".toml")))
        samples = log.n_samples()
        assert log.salvage.clean and not log.skipped_topics
    elif mode == "library_decoded":
        from mcap_ros2.decoder import DecoderFactory

        with open(path, "rb") as f:
            for _s, _c, msg, decoded in mcap.reader.make_reader(
                    f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
                messages += 1
                samples += decoded is not None
    elif mode == "raw_stream":
        with open(path, "rb") as f:
            for rec in mcap.stream_reader.StreamReader(f).records:
                if type(rec).__name__ == "Message":
                    messages += 1
                    samples += len(rec.data)
    elif mode == "raw_make_reader":
        with open(path, "rb") as f:
            for _schema, _channel, msg in mcap.reader.make_reader(f).iter_messages():
                messages += 1
                samples += len(msg.data)
    else:
        raise SystemExit(f"unknown mode {mode}")
    elapsed = time.perf_counter() - t0
    print(json.dumps({"mode": mode, "time_s": elapsed, "samples": samples, "messages": messages,
                      "peak_kb": _vmhwm_kb(), "baseline_kb": baseline,
                      "decoded_bytes": decoded_bytes}))


def make_block_run(seconds: float, rate_hz: float = 1000.0, seed: int = 1):
    """A full-sensor run of random-walk signals (not physics: only sizes matter here)."""
    from aptlab.runlog import RunLog, Topic, new_metadata, standard_topics

    rng = np.random.default_rng(seed)
    n = int(seconds * rate_hz)
    t0 = 1_796_947_200_000_000_000
    t = t0 + np.arange(n, dtype=np.int64) * int(1e9 / rate_hz)
    topics = {}
    for name, fields in standard_topics(4).items():
        if name == "/control/setpoint":
            ts = t[:: max(1, n // 10)]
            topics[name] = Topic(name, ts, {f: np.round(rng.normal(size=ts.size), 3) for f in fields})
            continue
        topics[name] = Topic(name, t, {f: np.round(6e4 + np.cumsum(rng.normal(0, 50, n)), 1)
                                       for f in fields})
    return RunLog(topics=topics, metadata=new_metadata("bench", "reference", t0, "bench"))


def make_json_run(seconds: float):
    from aptlab.runlog import RunLog, SHAFT_STATE, hub_topic

    full = make_block_run(seconds, seed=2)
    keep = [SHAFT_STATE, hub_topic(1, "left"), hub_topic(1, "right")]
    return RunLog(topics={k: full.topics[k] for k in keep}, metadata=full.metadata)


def write_ros2_run(seconds: float, path: Path) -> int:
    """The block run's DAQ topics as a ROS 2 file and its channel map beside it (``.toml``);
    returns the number of samples."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from foreign_logs import write_ros2

    run = make_block_run(seconds, seed=3)
    path.with_suffix(".toml").write_text(write_ros2(run, path))
    return run.n_samples()


def measure(mode: str, path: Path) -> dict:
    out = subprocess.run([sys.executable, __file__, "--child", mode, str(path)],
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=120.0, help="length of the block run [s]")
    ap.add_argument("--json-seconds", type=float, default=20.0, help="length of the JSON run [s]")
    ap.add_argument("--ros2-seconds", type=float, default=10.0, help="length of the ROS 2 run [s]")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--skip-1mib", action="store_true", help="do not write the 1 MiB-chunk file")
    ap.add_argument("--child", nargs=2, metavar=("MODE", "PATH"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(*args.child)
        return 0
    from aptlab.logs import write_run

    with tempfile.TemporaryDirectory() as tmp:
        files = {}
        block_run = make_block_run(args.seconds)
        cases = [("block protobuf zstd", block_run, "block", "protobuf", None),
                 ("block 1MiB chunks", block_run, "block", "protobuf", 1 << 20),
                 ("per-sample json zstd", make_json_run(args.json_seconds), "sample", "json", None)]
        if args.skip_1mib:
            del cases[1]
        for label, run, layout, encoding, chunk in cases:
            path = Path(tmp) / (label.replace(" ", "_") + ".mcap")
            t0 = time.perf_counter()
            kw = {} if chunk is None else {"chunk_size": chunk}
            write_run(path, run, layout, encoding, "zstd", **kw)
            wt = time.perf_counter() - t0
            n = run.n_samples()
            print(f"{label}: {n:,} samples, {os.path.getsize(path) / 1e6:.1f} MB, "
                  f"written in {wt:.2f} s ({n / wt / 1e6:.2f} M samples/s)")
            files[label] = (path, n)
            del run
        del block_run, cases
        print()
        header = (f"{'file':22s} {'reader':18s} {'time [s]':>9s} {'M samples/s':>12s} "
                  f"{'x raw':>6s} {'peak RSS [MB]':>14s} {'decoded [MB]':>13s}")
        print(header)
        print("-" * len(header))
        failures = []
        for label, (path, n) in files.items():
            best: dict[str, dict] = {}
            modes = ["aptlab", "raw_stream", "raw_make_reader", "aptlab+quality"]
            for _ in range(args.repeat):
                for mode in modes:
                    r = measure(mode, path)
                    if mode not in best or r["time_s"] < best[mode]["time_s"]:
                        best[mode] = r
            raw = min(best["raw_stream"]["time_s"], best["raw_make_reader"]["time_s"])
            decoded_mb = best["aptlab"]["decoded_bytes"] / 1e6
            for mode in modes:
                r = best[mode]
                rss = (r["peak_kb"] - r["baseline_kb"]) / 1e3
                ratio = r["time_s"] / raw
                print(f"{label:22s} {mode:18s} {r['time_s']:9.3f} {n / r['time_s'] / 1e6:12.2f} "
                      f"{ratio:6.2f} {rss:14.1f} {decoded_mb if mode == 'aptlab' else 0:13.1f}")
            a = best["aptlab"]
            ratio = a["time_s"] / raw
            mem = (a["peak_kb"] - a["baseline_kb"]) / 1e3 / max(decoded_mb, 1e-9)
            if label.startswith("block"):
                rate = n / a["time_s"]
                print(f"  -> {label}: {rate / 1e6:.2f} M samples/s (target >= 5), {ratio:.2f}x raw "
                      f"(target <= 1.5), peak memory {mem:.2f}x decoded (target <= ~2)")
                if label == "block protobuf zstd" and (rate < 5e6 or ratio > 1.5):
                    failures.append(label)
            else:
                print(f"  -> per-sample JSON: {ratio:.2f}x raw (target <= 3)")
                if ratio > 3:
                    failures.append(label)
            print()
        failures += ros2_case(Path(tmp), args.ros2_seconds, args.repeat)
        print("machine: " + " ".join(os.uname()[2:3]) + f", {os.cpu_count()} CPUs, load "
              + " ".join(f"{x:.1f}" for x in os.getloadavg()))
        print("targets met" if not failures else f"targets missed: {', '.join(failures)}")
    return 0


def ros2_case(tmp: Path, seconds: float, repeat: int) -> list[str]:
    """The ROS 2 file read through its map against the library's decode loop."""
    path = tmp / "ros2_cdr.mcap"
    t0 = time.perf_counter()
    n = write_ros2_run(seconds, path)
    print(f"ros2 cdr per-sample: {n:,} samples, {os.path.getsize(path) / 1e6:.1f} MB, "
          f"written in {time.perf_counter() - t0:.2f} s")
    best: dict[str, dict] = {}
    for _ in range(repeat):
        for mode in ("aptlab+map", "library_decoded"):
            r = measure(mode, path)
            if mode not in best or r["time_s"] < best[mode]["time_s"]:
                best[mode] = r
    ours, lib = best["aptlab+map"]["time_s"], best["library_decoded"]["time_s"]
    for mode, r in best.items():
        print(f"{'ros2 cdr':22s} {mode:18s} {r['time_s']:9.3f} {n / r['time_s'] / 1e6:12.2f}")
    print(f"  -> ROS 2 through the map: {lib / ours:.2f}x the speed of the library's decode loop "
          f"(target >= 0.5)")
    print()
    return [] if lib / ours >= 0.5 else ["ros2 cdr"]


if __name__ == "__main__":
    sys.exit(main())
