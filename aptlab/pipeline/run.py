"""One run through the pipeline: ingest, twin, compare, fusion, damage, recording.

:func:`process_run` is what the nightly calls for each run: it gives the run's status,
its tables for the store and its recording.

A run the twin cannot model (no setpoints, no shaft angle) skips the twin, compare and
fusion and is ``partial``: damage comes from its hub transducers, as ``aptlab damage``
counts it. A file without a sample of the log format is ``not_a_run``.
"""

from __future__ import annotations

import json
import logging
import re
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import pandas as pd

from aptlab.damage import DamageResult, damage_from_runlog
from aptlab.errors import AptlabError
from aptlab.facility import Facility, load_facility
from aptlab.pipeline.config import PipelineConfig
from aptlab.pipeline.models import facility_sha256, ingest, model_stages
from aptlab.pipeline.recording import write_run_recording
from aptlab.runlog import RunLog, safe_run_id
from aptlab.units import NS_PER_S

log = logging.getLogger(__name__)


@dataclass
class RunOutcome:
    """What processing one run gave: status, tables, timings, where the recording is."""

    source_path: str
    run_id: str
    facility_id: str
    run_date: str
    status: str                      # done, done_with_losses, partial, not_a_run, failed
    reason: str | None = None
    tables: dict[str, pd.DataFrame] = field(default_factory=dict)
    timings_s: dict[str, float] = field(default_factory=dict)
    quality: dict[str, Any] = field(default_factory=dict)
    recording: str | None = None
    rig_state: dict[str, Any] | None = None  # the twin update's fits, for later runs of the rig
    skipped_stages: dict[str, str] = field(default_factory=dict)  # stage -> why (a partial run)
    channel_map: dict[str, str] = field(default_factory=dict)     # the map it was read with (path, name, sha256)

    def summary(self) -> dict[str, Any]:
        """Everything but the tables: what crosses back from a worker."""
        out = asdict(self)
        out["tables"] = sorted(self.tables)
        return out


def _run_identity(runlog: RunLog, path: Path, run_name: str | None) -> tuple[str, str, str]:
    """The run's ``(run_id, facility_id, run date)``, safe as names in the store: the id
    the file's metadata gives, else ``run_name``, else the file's stem."""
    md = runlog.metadata
    run_id = safe_run_id(md.get("run_id") or run_name or path.stem, sanitise=True)
    facility_id = safe_run_id(md.get("facility_id") or "unknown", sanitise=True)
    start_ns = md.get("start_time_ns")
    try:
        start = int(start_ns) if start_ns is not None else (runlog.span_ns or (0, 0))[0]
    except ValueError:
        start = (runlog.span_ns or (0, 0))[0]
    date = time.strftime("%Y-%m-%d", time.gmtime(start / NS_PER_S))
    return run_id, facility_id, date


def _quality_summary(runlog: RunLog) -> dict[str, Any]:
    """The quality report and salvage in counts: what a night's summary shows of them."""
    q, s = runlog.quality, runlog.salvage
    out: dict[str, Any] = {}
    if q is not None:
        out["worst"] = q.worst()
        counts: dict[str, int] = {}
        for f in q.findings:
            counts[f.severity] = counts.get(f.severity, 0) + 1
        out["findings"] = counts
    if s is not None:
        out["lost_ranges"] = len(s.lost)
        out["chunks_skipped"] = s.chunks_skipped
        out["truncated"] = s.truncated
    out["skipped_topics"] = sorted(runlog.skipped_topics)
    return out


_ENCODING = re.compile(r"message encoding '([^']*)'")


def no_sample_reason(skipped_topics: Mapping[str, str]) -> str:
    """One line on why a file that read holds no run: its topics by what kept each out
    (``RunLog.skipped_topics``), foreign ones counted by message encoding."""
    foreign: dict[str, int] = {}
    other: dict[str, int] = {}
    for reason in skipped_topics.values():
        reason = reason.split("; ")[0]
        if reason.startswith(("foreign topic", "not in the channel map")):
            match = _ENCODING.search(reason)
            encoding = (match.group(1) if match else "") or "no encoding"
            foreign[encoding] = foreign.get(encoding, 0) + 1
        else:
            other[reason] = other.get(reason, 0) + 1
    parts = []
    if foreign:
        n = sum(foreign.values())
        parts.append(f"{n} foreign topic{'s' * (n != 1)} ({', '.join(sorted(foreign))}), map them with a channel map")
    parts += [f"{n} topic{'s' * (n != 1)} unread ({reason})" for reason, n in sorted(other.items())]
    return "no topic of the log format: " + ("; ".join(parts) or "the file holds no message")


def damage_tables(damage: DamageResult) -> dict[str, pd.DataFrame]:
    """The per-run damage tables the store keeps: the exact result (``damage_*``, which
    :func:`aptlab.store.stored_damage` sums over runs) and the tables an engineer reads."""
    exact = damage.to_tables()
    return {
        "damage_passes": exact["passes"],
        "damage_cycles": exact["cycles"],
        "damage_residues": exact["residues"],
        "damage_meta": pd.DataFrame({"json": [json.dumps(exact["meta"])]}),
        "stations": damage.station_table(),
        "totals": damage.totals(),
        "spectrum_mepdg": damage.load_spectrum_mepdg(),
        "spectrum_kN": damage.load_spectrum_kN(),
        "lateral_spectrum": damage.lateral_spectrum(),
        "rainflow": damage.rainflow_table(),
    }


STAGES = ("ingest", "twin", "compare", "fusion", "damage", "recording")
"""The stages of one run, in the order :func:`process_run` reports them."""


def process_run(path: str | Path, config: PipelineConfig = PipelineConfig(),
                out_dir: str | Path | None = None, facility: Facility | None = None,
                on_stage: Callable[[str], None] = lambda stage: None,
                rig_states: Mapping[str, Mapping[str, Any]] | None = None,
                run_name: str | None = None) -> RunOutcome:
    """Process one MCAP file into tables (and a recording in ``out_dir``).

    ``run_name`` is the run's id when its metadata has none (default: the file's stem).

    ``rig_states`` holds, per facility id, the rig state the last runs left (the twin
    update starts from it, :func:`~aptlab.pipeline.models.update_run_twin`); the
    outcome's ``rig_state`` is what this run leaves.

    ``on_stage(name)`` is called as each stage of :data:`STAGES` the pipeline runs
    starts (a progress bar). Never raises for a bad file: an unreadable log or one
    without the signals damage needs gives ``status="failed"`` with its reason, one
    without the twin's ``"partial"`` (:func:`~aptlab.pipeline.models.model_stages`), a
    file that read but holds no sample of the log format ``"not_a_run"``. Nor for
    a fault of aptlab's own in one run (a night goes on with the others): that run fails
    with the stage and the error as its reason, and the traceback is logged.
    """
    path = Path(path)
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    stage = ["ingest"]

    def enter(name: str) -> None:
        stage[0] = name
        on_stage(name)

    outcome = RunOutcome(str(path), safe_run_id(run_name or path.stem, sanitise=True), "unknown",
                         time.strftime("%Y-%m-%d"), "done", timings_s=timings)
    try:
        _process_run(outcome, config, out_dir, facility, enter, t0, timings, rig_states or {})
    except Exception as exc:                # not AptlabError: those are the file's, handled inside
        log.exception("%s: internal error in stage %s", path, stage[0])
        outcome.status, outcome.tables, outcome.recording = "failed", {}, None
        outcome.reason = f"internal error in stage {stage[0]}: {type(exc).__name__}: {exc}"[:500]
    timings.setdefault("total", time.perf_counter() - t0)       # the stages so far, of a failed run
    return outcome


def _process_run(outcome: RunOutcome, config: PipelineConfig, out_dir: str | Path | None,
                 facility: Facility | None, on_stage: Callable[[str], None], t0: float,
                 timings: dict[str, float], rig_states: Mapping[str, Mapping[str, Any]]) -> None:
    """:func:`process_run`'s stages, filling in ``outcome``; raises only for faults of
    aptlab's own."""
    path = Path(outcome.source_path)
    on_stage("ingest")
    try:
        runlog = ingest(path, config.ingest.map)
    except AptlabError as exc:
        outcome.status, outcome.reason = "failed", str(exc)
        return
    timings["ingest"] = time.perf_counter() - t0
    outcome.run_id, outcome.facility_id, outcome.run_date = _run_identity(runlog, path, outcome.run_id)
    outcome.quality = _quality_summary(runlog)
    outcome.channel_map = dict(runlog.channel_map)
    salvage = runlog.salvage
    clean = salvage is None or salvage.clean
    if not clean:
        outcome.status = "done_with_losses"
        outcome.reason = "; ".join(sorted({x.reason for x in salvage.lost}))[:500] or "read with losses"
    if not any(len(top) for top in runlog.topics.values()):
        outcome.status, outcome.reason = (("not_a_run", no_sample_reason(runlog.skipped_topics)) if clean
                                          else ("failed", f"{path}: no data could be read"))
        return
    facility = facility or runlog.facility or load_facility()
    if not runlog.metadata.get("facility_id"):        # a foreign log: the facility it is processed as
        outcome.facility_id = safe_run_id(facility.facility_id, sanitise=True)
    try:
        models = model_stages(runlog, facility, config, timings, on_stage=on_stage,
                              warm=rig_states.get(outcome.facility_id))
        if models.skipped:
            outcome.status, outcome.skipped_stages = "partial", models.skipped
        state = models.twin_update.rig_state() if models.twin_update is not None else None
        if state is not None:
            outcome.rig_state = {**state.to_dict(), "facility_sha256": facility_sha256(facility)}
        on_stage("damage")
        t = time.perf_counter()
        source_log, source = ((models.estimated, "fused") if models.estimated is not None
                              else (runlog, "hub"))
        damage = damage_from_runlog(source_log, facility, source=source,
                                    equivalency=config.damage.equivalency(),
                                    min_speed_mps=config.damage.min_speed_mps, run_id=outcome.run_id)
        timings["damage"] = time.perf_counter() - t
    except AptlabError as exc:
        outcome.status, outcome.reason = "failed", str(exc)
        return
    outcome.tables = damage_tables(damage)
    outcome.tables["quality"] = _findings_table(runlog)
    outcome.tables.update(models.tables(config.twin.estimate_rate_hz))
    if config.stages.recording and out_dir is not None:
        on_stage("recording")
        t = time.perf_counter()
        outcome.recording = str(write_run_recording(runlog, facility, damage,
                                                    Path(out_dir) / f"{outcome.run_id}.rrd",
                                                    config, models=models).path)
        timings["recording"] = time.perf_counter() - t
    timings["total"] = time.perf_counter() - t0


def _findings_table(runlog: RunLog) -> pd.DataFrame:
    """The quality report's findings, one row each (the store's ``quality`` table)."""
    cols = ["topic", "field", "kind", "severity", "start_ns", "end_ns", "count", "value", "message"]
    if runlog.quality is None:
        return pd.DataFrame(columns=cols)
    return pd.DataFrame([asdict(f) for f in runlog.quality.findings], columns=cols).astype(
        {"start_ns": "Int64", "end_ns": "Int64", "value": "float64"})
