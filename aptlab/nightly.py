"""The nightly job: every new run of a folder, processed into the store, once.

It finds the run files of the incoming folder and its sub-folders (``[ingest]``
patterns, :func:`scan_incoming`), the new ones by content hash, processes each in a worker process (or on
a Dask cluster) with :func:`aptlab.pipeline.process_run`, and commits its tables into
the store (:mod:`aptlab.store`) one run at a time. A worker writes its tables into the
store's staging folder and returns a small summary, so only file paths, parameters and
summaries cross process boundaries; the parent alone writes the catalog. A worker that
dies has its run tried again; a nightly killed at any point and started again ends with
the store an uninterrupted night would have given. At the end, still under the store's
write lock, the ``[retention]`` limits prune old recordings and estimates
(:func:`apply_retention`). Every file of the folder the night does not process is
named with its reason in the store (:meth:`aptlab.store.Store.set_skipped_files`) and
the report.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import fnmatch
import hashlib
import logging
import multiprocessing
import os
import resource
import shutil
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

from aptlab._threads import one_thread_per_process
from aptlab.errors import InputError
from aptlab.logs import decoded_size_bytes
from aptlab.pipeline import STAGES, PipelineConfig, RetentionSettings, pipeline_from_dict, process_run
from aptlab.pipeline.config import IngestSettings
from aptlab.report import NightSummary, write_night_report
from aptlab.runlog import safe_run_id
from aptlab.store import DONE, Pruned, SkippedFile, Store, StoreError, content_hash

log = logging.getLogger(__name__)

MEMORY_PER_DECODED_BYTE = 3.5
"""Bytes of worker memory a run needs per byte of its decoded log (int64 times and float64
fields of every topic: ~1.1 kB per millisecond of a full-sensor 1 kHz run, 4 GB an
hour), beyond the worker's start: what the local runner plans with. Measured growth of
the peak: 3.4 from a 10-minute to a 1-hour run (``benchmarks/nightly.py``), 2.5 from 30 s
to 120 s (``tests/test_nightly_memory.py``). Of it, :data:`ARRAYS_PER_DECODED_BYTE` are
the arrays alive at the peak; the rest is freed memory glibc keeps in its heap."""

ARRAYS_PER_DECODED_BYTE = 2.8
"""The arrays alive together at fusion's peak (the smoother), per decoded byte (138
arrays per sample): the log (0.8, its topics on one clock), the twin's log (0.8), the
filter's posterior states, variances and innovations (106 per sample, 0.8), the
smoothed outputs (48, 0.35), and the smoother's blocks."""

WORKER_START_BYTES = 600e6
"""A worker's memory before its run: interpreter, numpy, numba, pybullet, rerun [bytes]."""

UNINDEXED_EXPANSION = 4.0
"""Decoded bytes per file byte assumed for a log without a usable summary (a truncated
one): its chunks' sizes are unknown before reading. The log format's zstd chunks of
noisy 1 kHz floats decode to 1.55 times the file; 4 leaves room for better compression."""


@dataclasses.dataclass
class IncomingFiles:
    """What a night finds in its incoming folder (:func:`scan_incoming`)."""

    new: list[tuple[Path, str, str]] = dataclasses.field(default_factory=list)
    """(path, sha256, run name) of each content the store has not processed, once."""
    others: list[tuple[Path, str]] = dataclasses.field(default_factory=list)
    """(path, sha256) of the run files done already or copies of a new one."""
    not_runs: list[SkippedFile] = dataclasses.field(default_factory=list)
    """Files matching no pattern, folders that cannot be listed."""


def scan_incoming(incoming: Path, store: Store, ingest: IngestSettings = IngestSettings(),
                  progress: Callable[[Iterable], Iterable] = iter) -> IncomingFiles:
    """The files of ``incoming`` and its sub-folders, sorted into new runs, runs seen
    before and files that are no runs.

    A run file matches one of ``ingest.patterns``; the new ones are those whose content
    (SHA-256) the store has not processed, one per distinct content (a renamed copy of a
    file counts once). Hidden files and folders, the store's own files (a store inside
    the folder) and files matching ``ingest.ignore`` are left out quietly; every other
    file is a run file or a :class:`~aptlab.store.SkippedFile` with its reason.
    """
    out = IncomingFiles()
    runs = []
    for path in _files_under(incoming, store, out.not_runs):
        rel = path.relative_to(incoming).parts
        if any(glob_match(rel, pattern) for pattern in ingest.patterns):
            runs.append(path)
        elif not any(glob_match(rel, pattern) for pattern in ingest.ignore):
            out.not_runs.append(SkippedFile(str(path), "not a run file: matches none of [ingest] patterns "
                                            + ", ".join(map(repr, ingest.patterns))))
    seen = set()
    new = []
    for path in progress(runs):
        sha = content_hash(path)
        rec = store.lookup(sha)
        if sha in seen or (rec is not None and rec.status in DONE):
            out.others.append((path, sha))
        else:
            new.append((path, sha))
        seen.add(sha)
    names = run_names(new, incoming, {r.content_sha256: r.run_id for r in store.runs()})
    out.new = [(path, sha, name) for (path, sha), name in zip(new, names)]
    return out


def _files_under(incoming: Path, store: Store, unlisted: list[SkippedFile]) -> list[Path]:
    """The regular files under ``incoming`` (a link to one counts; linked folders are
    not entered), sorted, but hidden ones and the store's own. A folder that cannot be
    listed goes into ``unlisted`` with the OS's reason."""
    def cannot_list(exc: OSError) -> None:
        unlisted.append(SkippedFile(str(exc.filename), f"cannot list this folder ({exc.strerror or exc})"))

    out = []
    for folder, dirs, files in os.walk(incoming, onerror=cannot_list):
        here = Path(folder)
        dirs[:] = sorted(d for d in dirs if not d.startswith(".") and not store.owns(here / d))
        out += [here / f for f in sorted(files)
                if not f.startswith(".") and not store.owns(here / f) and (here / f).is_file()]
    return out


def glob_match(parts: tuple[str, ...], pattern: str) -> bool:
    """Whether a relative path (its ``parts``) matches a glob pattern: ``*``, ``?`` and
    ``[...]`` within one name (case-sensitive), ``**`` for any number of folders, none too."""
    return _match(parts, tuple(pattern.split("/")))


def _match(parts: tuple[str, ...], pattern: tuple[str, ...]) -> bool:
    if not pattern:
        return not parts
    if pattern[0] == "**":
        return any(_match(parts[k:], pattern[1:]) for k in range(len(parts) + 1))
    return bool(parts) and fnmatch.fnmatchcase(parts[0], pattern[0]) and _match(parts[1:], pattern[1:])


def run_names(new: list[tuple[Path, str]], incoming: Path, catalog: Mapping[str, str]) -> list[str]:
    """The id of each new run (path, sha256) when its metadata gives none: the file's
    stem, unless another new file has the same stem or another content of the store
    (``catalog``: sha256 -> run_id) has it as its id; then its path relative to
    ``incoming`` (``2026-12-21/run.mcap``: ``2026-12-21_run``), with a hash of that path
    if even this is taken."""
    taken: dict[str, set[str]] = {}
    for sha, run_id in catalog.items():
        taken.setdefault(run_id, set()).add(sha)
    stems = [safe_run_id(path.stem, sanitise=True) for path, _ in new]
    names = []
    for (path, sha), stem in zip(new, stems):
        if stems.count(stem) == 1 and not taken.get(stem, set()) - {sha}:
            names.append(stem)
            continue
        rel = path.relative_to(incoming).with_suffix("")
        name = safe_run_id("_".join(rel.parts), sanitise=True)
        if taken.get(name, set()) - {sha} or name in names or name in stems:
            name = f"{name}-{hashlib.sha1(rel.as_posix().encode()).hexdigest()[:8]}"
        names.append(name)
    return names


def stage_run(path: str, sha: str, staging_root: str, config_dict: dict[str, Any],
              rig_states: dict[str, dict] | None = None, run_name: str | None = None) -> dict[str, Any]:
    """Worker entry: process one file into ``staging_root/sha`` and return its summary.

    ``rig_states`` are the store's last rig states per facility, where the twin update
    starts, ``run_name`` the run's id if its metadata has none
    (:func:`aptlab.pipeline.process_run`).

    Takes only a path and plain parameters and returns plain data, so it runs the
    same in a local process and on a Dask worker with the store on a shared disk. The
    summary's ``peak_rss_bytes`` is the worker process's peak resident memory so far
    (over every run it did) [bytes], ``wall_ns`` when the run started and ended (epoch [ns]).
    """
    started_ns = time.time_ns()
    config = pipeline_from_dict(config_dict, source="pipeline")
    staging = Path(staging_root) / sha
    staging.mkdir(parents=True, exist_ok=True)
    stage_file = _stage_file(staging_root, sha)

    def on_stage(name: str) -> None:        # for the parent's progress bars; atomic
        tmp = stage_file.with_suffix(".tmp")
        tmp.write_text(name)
        os.replace(tmp, stage_file)

    try:
        outcome = process_run(path, config, out_dir=staging, on_stage=on_stage, rig_states=rig_states,
                              run_name=run_name)
    finally:
        stage_file.unlink(missing_ok=True)
    for name, table in outcome.tables.items():
        table.to_parquet(staging / f"{name}.parquet", index=False)
    summary = outcome.summary()
    summary["sha256"] = sha
    summary["peak_rss_bytes"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024   # Linux: kB
    summary["wall_ns"] = (started_ns, time.time_ns())
    return summary


def _stage_file(staging_root: str | Path, sha: str) -> Path:
    """Where a worker writes the stage its run is in (beside the run's staging folder)."""
    return Path(staging_root) / f"{sha}.stage"


class _RunBars:
    """A progress bar per run in flight, at the stage its worker last reported."""

    def __init__(self, progress: Callable[..., Any], staging_root: Path) -> None:
        self.progress, self.staging_root = progress, staging_root
        self.bars: dict[str, Any] = {}
        self.stages: dict[str, str] = {}

    def update(self, in_flight: list[tuple[str, str, str]]) -> None:
        """Show the runs ``in_flight`` ((path, sha, run name) jobs); close the others' bars."""
        now = {sha for _, sha, _ in in_flight}
        for sha in [s for s in self.bars if s not in now]:
            self.bars.pop(sha).close()
        for path, sha, _ in in_flight:
            if sha not in self.bars:
                self.bars[sha] = self.progress(None, total=len(STAGES), desc=Path(path).name, unit="stage")
            try:
                stage = _stage_file(self.staging_root, sha).read_text()
            except OSError:
                continue
            if stage in STAGES and self.stages.get(sha) != stage:
                self.stages[sha] = stage
                self.bars[sha].n = STAGES.index(stage)
                self.bars[sha].set_postfix_str(stage)

    def close(self) -> None:
        self.update([])


def with_channel_map(config: PipelineConfig, path: str | Path) -> PipelineConfig:
    """``config`` reading its runs through the channel map ``path`` (checked now, so a bad
    map is one error before the night starts, not one per run)."""
    from aptlab.logs.channelmap import load_channel_map

    load_channel_map(path)
    return dataclasses.replace(config, ingest=dataclasses.replace(config.ingest, map=str(Path(path).resolve())))


def nightly(incoming: str | Path, store_root: str | Path, config: PipelineConfig = PipelineConfig(),
            *, workers: int | None = None, scheduler: str | None = None,
            progress: Callable[..., Any] | None = None) -> NightSummary:
    """Process every new run of ``incoming`` into the store at ``store_root``.

    ``scheduler`` is a Dask scheduler address (``tcp://host:8786``); without it the
    runs go to ``workers`` local processes. ``progress(iterable, total=, desc=)`` wraps
    the loops (tqdm). Raises :class:`StoreBusyError` if another nightly holds the store.
    The summary names every file of ``incoming`` it did not process (``skipped``).
    """
    incoming = Path(incoming)
    if not incoming.is_dir():
        raise InputError(f"{incoming}: no such folder of incoming runs")
    if config.ingest.map:
        config = with_channel_map(config, config.ingest.map)
    wrap = progress or (lambda it, **kw: it)
    summary = NightSummary()
    with Store.open(store_root) as store, store.write_lock(wait_s=config.run.lock_wait_s):
        found = scan_incoming(incoming, store, config.ingest, lambda it: wrap(it, desc="hashing", unit="file"))
        new = found.new
        summary.found, summary.already_done = len(new) + len(found.others), len(found.others)
        staging = store.root / ".staging"
        bars = _RunBars(progress, staging) if progress is not None else None
        runner = _dask_runner(scheduler) if scheduler else _local_runner(
            workers or config.run.workers, config.run.max_attempts, int(config.run.memory_GB * 1e9) or None,
            on_wait=bars.update if bars is not None else None)
        if not config.twin.cache_dir:
            config = dataclasses.replace(config, twin=dataclasses.replace(config.twin,
                                                                          cache_dir=str(store.twin_cache.resolve())))
        results = runner([(str(p), sha, name) for p, sha, name in new], str(staging), config.to_dict(),
                         store.rig_states)
        not_runs: dict[str, SkippedFile] = {}
        try:
            for res in wrap(results, total=len(new), desc="runs", unit="run"):
                _commit(store, res, summary, not_runs)
        finally:
            if bars is not None:
                bars.close()
        _note_names_and_skipped(store, incoming, found, not_runs, summary)
        summary.pruned = apply_retention(store, config.retention)      # first: the report links what is kept
        summary.report = str(write_night_report(store, summary))
    return summary


def _note_names_and_skipped(store: Store, incoming: Path, found: IncomingFiles, not_runs: dict[str, SkippedFile],
                     summary: NightSummary) -> None:
    """After the runs: every name a processed content came under, and the files not
    processed (``not_runs``: the run files that held no run, by sha256) into the store
    and ``summary``."""
    skipped = found.not_runs + list(not_runs.values())
    for path, sha in found.others:
        if store.lookup(sha) is not None:
            store.note_name(str(path), sha)
        elif sha in not_runs:                # a copy of a file that is no run
            skipped.append(dataclasses.replace(not_runs[sha], source_path=str(path)))
            summary.found, summary.already_done = summary.found - 1, summary.already_done - 1
    summary.found -= len(not_runs)
    summary.skipped = store.set_skipped_files(incoming, sorted(skipped, key=lambda f: f.source_path))
    for f in summary.skipped:
        log.warning("file=%s status=not_processed reason=%r", f.source_path, f.reason)


def apply_retention(store: Store, retention: RetentionSettings) -> list[Pruned]:
    """Prune the recordings and estimates beyond the ``[retention]`` limits (the caller
    holds the store's write lock); returns what was removed."""
    limits = {"recording": (retention.recordings_nights, retention.recordings_max_GB),
              "estimates": (retention.estimates_nights, retention.estimates_max_GB)}
    pruned = []
    for kind, (nights, max_gb) in limits.items():
        pruned += store.prune(kind, keep_nights=nights, max_bytes=int(max_gb * 1e9))
    pruned += store.prune_twin_cache(int(retention.twin_cache_GB * 1e9))
    if pruned:
        log.info("retention: removed %d files, %.1f MB", len(pruned), sum(p.size_bytes for p in pruned) / 1e6)
    return pruned


def _commit(store: Store, res: dict[str, Any], summary: NightSummary, not_runs: dict[str, SkippedFile]) -> None:
    """Move one worker's staged run into the store and record it; a file that proved
    to be no run goes into ``not_runs`` (sha256 -> its entry) instead."""
    sha = res["sha256"]
    if res["status"] == "not_a_run":
        shutil.rmtree(store.staging_path(sha), ignore_errors=True)
        store.forget_failed(sha)              # a failed row of this content, if any: it is no run
        not_runs[sha] = SkippedFile(res["source_path"], res["reason"], sha)
        return
    size = os.path.getsize(res["source_path"]) if os.path.exists(res["source_path"]) else 0
    store.begin_run(sha, res["run_id"], res["facility_id"], res["run_date"], res["source_path"], size)
    if res["status"] == "failed":
        store.fail_run(sha, res["reason"] or "failed")
        summary.failed.append(res)
        log.warning("run=%s file=%s status=failed reason=%r", res["run_id"], res["source_path"], res["reason"])
        return
    try:
        store.finish_run(sha, None, losses=res["status"] == "done_with_losses", reason=res["reason"],
                         timings_s=res["timings_s"], quality=res["quality"], rig_state=res.get("rig_state"),
                         skipped_stages=res.get("skipped_stages"), channel_map=res.get("channel_map"))
    except StoreError as exc:
        res = {**res, "status": "failed", "reason": str(exc)}
        summary.failed.append(res)
        return
    summary.processed.append(res)
    log.info("run=%s status=%s seconds=%.1f peak_rss_MB=%.0f", res["run_id"], res["status"],
             res["timings_s"].get("total", 0.0), res.get("peak_rss_bytes", 0) / 1e6)


def run_memory_bytes(path: str | Path) -> int:
    """Memory a worker needs for the run in ``path`` [bytes]: its start
    (:data:`WORKER_START_BYTES`) plus :data:`MEMORY_PER_DECODED_BYTE` times the decoded
    log. The decoded size comes from the MCAP summary without reading the data: the
    chunk index's uncompressed bytes (the log format's blocks decode to about as many:
    0.664 GB of chunks, 0.66 GB decoded for a 10-minute run), else, for a file without
    a usable summary, :data:`UNINDEXED_EXPANSION` times its size."""
    decoded = decoded_size_bytes(path)
    size = os.path.getsize(path)
    decoded = decoded or UNINDEXED_EXPANSION * size
    return int(WORKER_START_BYTES + MEMORY_PER_DECODED_BYTE * decoded)


def _local_runner(workers: int, max_attempts: int, memory_bytes: int | None = None,
                  on_wait: Callable[[list[tuple[str, str, str]]], None] | None = None):
    """Runs staged jobs in local processes; a run whose worker died is tried again.

    Runs start while the memory they need (:func:`run_memory_bytes`) fits in
    ``memory_bytes`` (default: the machine's available memory when the night starts)
    beside the runs in flight; one always runs, however large. Two hour-long runs at
    once would not fit in 24 GB, and a worker the kernel kills for memory breaks the
    pool for every run in it. ``on_wait`` is called with the (path, sha, run name) of
    the runs in flight twice a second while they run (the per-run progress bars)."""

    def run(jobs: list[tuple[str, str, str]], staging: str, config_dict: dict, rig_states: Callable[[], dict]):
        import psutil

        budget = memory_bytes or psutil.virtual_memory().available
        need = {sha: run_memory_bytes(p) if os.path.exists(p) else 0 for p, sha, _ in jobs}
        attempts = {sha: 0 for _, sha, _ in jobs}
        pending = list(jobs)

        def retry_or_give_up(job: tuple[str, str, str]):
            """A run whose worker died: again in a new pool, or failed after max_attempts."""
            attempts[job[1]] += 1
            if attempts[job[1]] >= max_attempts:
                yield _died(*job, attempts[job[1]])
            else:
                log.warning("worker died on %s; trying again", job[0])
                pending.append(job)

        while pending:
            ctx = multiprocessing.get_context("forkserver")
            with cf.ProcessPoolExecutor(max_workers=max(1, min(workers, len(pending))), mp_context=ctx,
                                        initializer=one_thread_per_process) as pool:
                queue, pending, running, broken = pending, [], {}, False

                def fits(sha: str) -> bool:
                    return not running or sum(need[s] for _, s, _ in running.values()) + need[sha] <= budget

                while queue or running:
                    while queue and len(running) < workers and fits(queue[0][1]):
                        job = queue.pop(0)
                        p, sha, name = job
                        if need[sha] > budget:
                            log.warning("run %s needs about %.1f GB, more than the %.1f GB available: it runs alone",
                                        p, need[sha] / 1e9, budget / 1e9)
                        try:
                            running[pool.submit(stage_run, p, sha, staging, config_dict, rig_states(),
                                                name)] = job
                        except cf.process.BrokenProcessPool:     # a worker died since the last wait
                            broken = True
                            yield from retry_or_give_up(job)
                            break
                    if on_wait is not None:
                        on_wait(list(running.values()))
                    done, _ = cf.wait(running, timeout=0.5 if on_wait else None, return_when=cf.FIRST_COMPLETED)
                    for fut in done:
                        job = running.pop(fut)
                        try:
                            yield fut.result()
                        except cf.process.BrokenProcessPool:
                            broken = True
                            yield from retry_or_give_up(job)
                    if broken:           # what is in flight or queued goes to a new pool
                        pending += [running[f] for f in running] + queue
                        for f in running:
                            f.cancel()
                        break
    return run


def _died(path: str, sha: str, run_name: str, attempts: int) -> dict[str, Any]:
    return {"sha256": sha, "source_path": path, "run_id": run_name,
            "facility_id": "unknown", "run_date": time.strftime("%Y-%m-%d"), "status": "failed",
            "reason": f"the worker process died {attempts} times on this run", "timings_s": {},
            "quality": {}, "tables": [], "recording": None}


def _dask_runner(address: str):
    """Runs staged jobs on an existing Dask distributed cluster (paths and parameters only)."""

    def run(jobs: list[tuple[str, str, str]], staging: str, config_dict: dict, rig_states: Callable[[], dict]):
        from distributed import Client, as_completed

        try:
            client = Client(address, timeout="20s")
        except (OSError, TimeoutError) as exc:
            raise InputError(f"cannot reach the Dask scheduler at {address} ({exc})") from None
        try:
            states = rig_states()            # every run is submitted at once: tonight's fits come next night
            futures = [client.submit(stage_run, p, sha, staging, config_dict, states, name, key=f"aptlab-{sha}",
                                     pure=False, retries=2) for p, sha, name in jobs]
            for fut in as_completed(futures):
                yield fut.result()
        finally:
            client.close()
    return run
