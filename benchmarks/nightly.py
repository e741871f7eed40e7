"""Benchmark: the nightly job's throughput with 1 and 2 worker processes, and the memory
of one worker against the length of its run.

Throughput: a night of ``N_RUNS`` simulated rough-road runs (different seeds) of
``RUN_S`` seconds each at 1 kHz is processed with every stage (twin, fusion, damage,
compare, recording) into a fresh store with 1 and then 2 workers; printed next to the
single-run replay time measured in the same run: runs per hour, samples per second, the
speed-up from 1 to 2 workers and the hours of log per hour of processing. Targets:
at least 1.8x from 1 to 2 workers; 8 h of 1 kHz logs in under 1 h.

Memory: a 10-minute and a 1-hour rough-road run, each alone through the nightly's local
worker path (a fresh worker process, every stage), with the worker's peak resident
memory (its own ``getrusage`` maximum, returned with the run's summary) printed next to
the run's decoded size (int64 times and float64 fields of every topic). Target (memory
per worker stays bounded on a 1 h run): from the short to the long run the
peak grows by at most :data:`aptlab.nightly.MEMORY_PER_DECODED_BYTE` times the decoded
growth, what the local runner admits runs by (printed beside the arrays the peak needs,
:data:`aptlab.nightly.ARRAYS_PER_DECODED_BYTE`). A watchdog stops the worker when the machine has less than ``MEMORY_FLOOR``
available, so the benchmark never runs it out of memory; that run's peak is then
reported as above the worker's memory at the stop.

Realistic: the same night on runs of the fusion case's rig (worn damper, softer tyres, the
pavement's unknown construction roughness, noise), beside the ideal case, one worker:
each run's time against real time and each stage's share. Targets: a realistic 10-min
run at >= 20x real time (<= 30 s), the twin update <= 10 s cold and <= 2 s warm (a later
run of the same rig, from the store's fits), a warm run <= 1.2x a run with the update off.

Usage: ``python benchmarks/nightly.py [N_RUNS [RUN_S]] [--only throughput|realistic|memory]``.
"""

import argparse
import concurrent.futures as cf
import dataclasses
import multiprocessing
import tempfile
import threading
import time
from pathlib import Path

import psutil                       # installed with distributed

from aptlab.logs import write_run
from aptlab.nightly import ARRAYS_PER_DECODED_BYTE, MEMORY_PER_DECODED_BYTE, nightly
from aptlab.pipeline import PipelineConfig, pipeline_from_dict, replay
from aptlab.twin.scenario import load_scenario, simulate_scenario

SCENARIO = Path(__file__).resolve().parents[1] / "data" / "scenarios" / "rough_road.toml"
MEMORY_RUNS_S = (600.0, 3600.0)
MEMORY_FLOOR = 2e9
"""Available memory of the machine [bytes] below which the watchdog stops the worker."""


def throughput(tmp: Path, n_runs: int, run_s: float) -> list[str]:
    """Prints the throughput figures; returns the targets missed."""
    incoming = tmp / "in"
    incoming.mkdir(parents=True)
    samples = 0
    scenario = load_scenario(SCENARIO)
    for k in range(n_runs):
        log = simulate_scenario(scenario, duration_s=run_s, seed=100 + k)
        log.metadata["run_id"] = f"bench-{k:03d}"
        samples += sum(len(t) * len(t.fields) for t in log.topics.values())
        write_run(incoming / f"bench-{k:03d}.mcap", log)
    t0 = time.perf_counter()
    replay(incoming / "bench-000.mcap", tmp / "one.rrd")
    single_s = time.perf_counter() - t0
    wall = {}
    for workers in (1, 2):
        t0 = time.perf_counter()
        summary = nightly(incoming, tmp / f"store{workers}", PipelineConfig(), workers=workers)
        wall[workers] = time.perf_counter() - t0
        assert summary.ok and len(summary.processed) == n_runs
    log_h = n_runs * run_s / 3600.0
    for workers, s in wall.items():
        print(f"nightly: {workers} worker(s): {n_runs} runs of {run_s:.0f} s in {s:6.1f} s | "
              f"{n_runs / s * 3600:7.0f} runs/h | {samples / s / 1e6:5.2f} M samples/s | "
              f"{log_h / (s / 3600):5.1f} h of log per hour")
    speedup = wall[1] / wall[2]
    print(f"nightly: single-run replay {single_s:.1f} s; per run with 1 worker {wall[1] / n_runs:.1f} s; "
          f"speed-up 1 -> 2 workers {speedup:.2f}x")
    missed = []
    if speedup < 1.8:
        missed.append("2 workers are less than 1.8x faster than 1")
    if log_h / (wall[2] / 3600) < 8.0:
        missed.append("8 h of log would take more than 1 h")
    return missed


REALISTIC = Path(__file__).resolve().parents[1] / "data" / "scenarios" / "fusion_class_c.toml"
"""A rig that differs from its model as a facility's does: softer tyres on trolleys 1-2, a
worn damper on trolley 3, the pavement's construction roughness the twin does not know."""


def _night(incoming: Path, store: Path, config: PipelineConfig) -> list[dict]:
    """One nightly of ``incoming`` on one worker: each run's stage timings [s], in the order done."""
    summary = nightly(incoming, store, config, workers=1)
    assert summary.ok and summary.processed, summary.failed
    return [r["timings_s"] for r in summary.processed]


def _shares(t: dict) -> str:
    stages = ("ingest", "twin", "compare", "twin_update", "fusion", "damage", "recording")
    rest = {k: t.get(k, 0.0) - (t.get("twin_update", 0.0) if k == "fusion" else 0.0) for k in stages}
    return ", ".join(f"{k} {v:.1f} s ({v / t['total']:.0%})" for k, v in rest.items() if v > 0)


def realistic(tmp: Path, n_runs: int, run_s: float) -> list[str]:
    """The nightly on runs of a rig that differs from its model beside the ideal case (the
    rough road: the twin equals the rig), one worker: the first realistic run fits the rig
    cold, the later ones start from its fits; the same runs with the update off. Prints
    each run's time against real time and each stage's share; returns the targets missed."""
    ideal_in, real_in = tmp / "ideal", tmp / "real"
    ideal_in.mkdir(parents=True)
    real_in.mkdir(parents=True)
    ideal, real = load_scenario(SCENARIO), load_scenario(REALISTIC)
    for k in range(n_runs):
        write_run(ideal_in / f"ideal-{k}.mcap", simulate_scenario(ideal, duration_s=run_s, seed=100 + k))
        # the same rig and pavement; a day's runs start wherever the last one stopped
        shifted = dataclasses.replace(real, start_angle_rad=real.start_angle_rad + 2.1 * k)
        log = simulate_scenario(shifted, duration_s=run_s)
        log.metadata["run_id"] = f"real-{k}"
        write_run(real_in / f"real-{k}.mcap", log)
    no_recording = {"stages": {"recording": False}}
    ideal_t = _night(ideal_in, tmp / "ideal-store", pipeline_from_dict(no_recording))
    real_t = _night(real_in, tmp / "real-store", pipeline_from_dict(no_recording))
    off_t = _night(real_in, tmp / "off-store", pipeline_from_dict({**no_recording, "twin": {"update": False}}))
    mapped_t = _night(real_in, tmp / "mapped-store",
                      pipeline_from_dict({**no_recording, "twin": {"update_fit": "space-mapping"}}))
    for label, times in (("ideal (rig = model)", ideal_t), ("realistic, update off", off_t),
                         ("realistic", real_t), ("realistic, space-mapping", mapped_t[:1])):
        for k, t in enumerate(times):
            which = " (cold)" if label.startswith("realistic") and k == 0 and "off" not in label \
                else " (warm)" if label == "realistic" else ""
            print(f"nightly {label}{which}: {run_s:.0f} s run in {t['total']:5.1f} s = "
                  f"{run_s / t['total']:5.1f}x real time | {_shares(t)}")
    cold, warm = real_t[0], real_t[1:]
    warm_total = max(t["total"] for t in warm) if warm else float("nan")
    off_total = max(t["total"] for t in off_t[1:]) if warm else float("nan")
    print(f"nightly realistic: update cold {cold.get('twin_update', 0):.1f} s, warm "
          f"{max(t.get('twin_update', 0) for t in warm) if warm else float('nan'):.2f} s; a warm run "
          f"{warm_total / off_total:.2f}x a run with the update off; the realistic cold run "
          f"{cold['total'] / ideal_t[0]['total']:.1f}x the ideal one; with [twin] update_fit = "
          f"\"space-mapping\" the cold update {mapped_t[0].get('twin_update', 0):.1f} s "
          f"({cold.get('twin_update', 0) / max(mapped_t[0].get('twin_update', 0), 1e-9):.1f}x faster)")
    missed = []
    if run_s / cold["total"] < 20.0:
        missed.append(f"a realistic cold run at {run_s / cold['total']:.1f}x real time, under 20x")
    if cold.get("twin_update", 0.0) > 10.0:
        missed.append(f"the cold update takes {cold.get('twin_update', 0.0):.0f} s, over 10 s")
    if warm and max(t.get("twin_update", 0.0) for t in warm) > 2.0:
        missed.append("a warm update takes over 2 s")
    if warm and warm_total > 1.2 * off_total:
        missed.append(f"a warm run takes {warm_total / off_total:.2f}x one with the update off, over 1.2x")
    return missed


def simulate_run(path: str, run_s: float) -> int:
    """Simulate a rough-road run of ``run_s`` [s] into ``path``; returns its decoded size:
    each topic's int64 times and float64 fields, as the reader decodes them [bytes]."""
    log = simulate_scenario(load_scenario(SCENARIO), duration_s=run_s, seed=100)
    write_run(path, log)
    return sum(t.t_ns.nbytes + sum(v.nbytes for v in t.fields.values()) for t in log.topics.values())


def worker_peak(incoming: Path, store: Path) -> tuple[float, bool, float]:
    """The nightly over ``incoming`` with one worker: (its peak RSS [bytes], whether the
    watchdog stopped it (the peak is then its RSS at the stop), wall time [s])."""
    done = threading.Event()
    seen = [0]

    def watch() -> None:
        me = psutil.Process()
        while not done.wait(0.05):
            short = psutil.virtual_memory().available < MEMORY_FLOOR
            for proc in me.children(recursive=True):
                try:
                    seen[0] = max(seen[0], proc.memory_info().rss)
                    if short:
                        proc.kill()
                except psutil.NoSuchProcess:
                    pass

    watchdog = threading.Thread(target=watch, daemon=True)
    watchdog.start()
    t0 = time.perf_counter()
    try:
        summary = nightly(incoming, store, pipeline_from_dict({"run": {"max_attempts": 1}}), workers=1)
    finally:
        done.set()
        watchdog.join()
    wall = time.perf_counter() - t0
    if summary.failed:
        assert "died" in summary.failed[0]["reason"], summary.failed[0]["reason"]
        return seen[0], True, wall
    return summary.processed[0]["peak_rss_bytes"], False, wall


def memory(tmp: Path) -> list[str]:
    """Prints one worker's peak RSS for the runs of MEMORY_RUNS_S; returns the targets missed."""
    rows = []
    for run_s in MEMORY_RUNS_S:
        incoming = tmp / f"mem{run_s:g}"
        incoming.mkdir(parents=True)
        with cf.ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("forkserver")) as pool:
            decoded = pool.submit(simulate_run, str(incoming / "run.mcap"), run_s).result()   # its memory goes with it
        peak, stopped, wall = worker_peak(incoming, tmp / f"memstore{run_s:g}")
        (incoming / "run.mcap").unlink()
        more = "more than " if stopped else ""
        print(f"nightly memory: {run_s / 60:4.0f}-min run: decoded {decoded / 1e9:5.2f} GB | worker peak RSS "
              f"{more}{peak / 1e9:5.2f} GB{' (stopped: the machine ran short)' if stopped else ''} | {wall:5.0f} s")
        rows.append((run_s, decoded, peak, stopped))
    (short_s, short_dec, short_peak, short_stopped), (long_s, long_dec, long_peak, stopped) = rows
    assert not short_stopped, "the short run alone runs the machine short of memory"
    hours = (long_s - short_s) / 3600.0
    ratio = (long_peak - short_peak) / (long_dec - short_dec)
    more = "more than " if stopped else ""
    print(f"nightly memory: the worker's peak grows {more}{(long_peak - short_peak) / hours / 1e9:.1f} GB per "
          f"hour of log, the decoded log {(long_dec - short_dec) / hours / 1e9:.1f} GB per hour: {more}{ratio:.1f} x "
          f"(the runner plans with {MEMORY_PER_DECODED_BYTE:g} x; the arrays at the peak are {ARRAYS_PER_DECODED_BYTE:g} x)")
    if stopped or ratio > MEMORY_PER_DECODED_BYTE:
        return [f"the worker's memory grows {more}{ratio:.1f} x the decoded log, over "
                f"{MEMORY_PER_DECODED_BYTE:g} x"]
    return []


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("n_runs", type=int, nargs="?", default=4, help="runs of the throughput night")
    parser.add_argument("run_s", type=float, nargs="?", default=600.0, help="length of each of them [s]")
    parser.add_argument("--only", choices=("throughput", "realistic", "memory"))
    args = parser.parse_args()
    missed = []
    with tempfile.TemporaryDirectory() as tmp:
        if args.only in (None, "throughput"):
            missed += throughput(Path(tmp) / "throughput", args.n_runs, args.run_s)
        if args.only in (None, "realistic"):
            missed += realistic(Path(tmp) / "realistic", min(args.n_runs, 3), args.run_s)
        if args.only in (None, "memory"):
            missed += memory(Path(tmp) / "memory")
    assert not missed, "; ".join(missed)


if __name__ == "__main__":
    main()
