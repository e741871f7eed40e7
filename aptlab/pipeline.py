"""The pipeline layer: the stages composed into the processing of one run.

Stages stand side by side (logs, twin, fusion, damage, compare, recording); only this
module (and :mod:`aptlab.nightly`, over many runs) calls them in order. One run:

    ingest (read + salvage + quality) -> twin -> fusion -> damage -> compare -> recording

driven by a pipeline definition (``pipelines/nightly.toml``, :class:`PipelineConfig`).
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import logging
import multiprocessing
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np
import pandas as pd

from aptlab import config as cfg
from aptlab.damage import DamageResult, LoadEquivalency, damage_from_runlog
from aptlab.errors import AptlabError, ConfigError, InputError
from aptlab.facility import Facility, load_facility
from aptlab.runlog import SETPOINT, SHAFT_STATE, SIDES, RunLog, Topic, parse_wheel_topic, safe_run_id
from aptlab.units import INCH, NS_PER_S

log = logging.getLogger(__name__)

PIPELINE_FORMAT_VERSION = 1


# --- configuration -----------------------------------------------------------------------

@dataclass(frozen=True)
class StageSettings:
    """Which optional stages run."""

    twin: bool = cfg.flag(True, "run the pybullet twin on each run (needed by fusion and compare)")
    fusion: bool = cfg.flag(True, "estimate every wheel's contact forces (Kalman, twin as prior)")
    compare: bool = cfg.flag(True, "measured against modelled, per channel")
    recording: bool = cfg.flag(True, "write a Rerun recording (.rrd) of each run")


@dataclass(frozen=True)
class TwinSettings:
    """The twin's numerics and, for runs of the real facility, the test pavement's road."""

    dt_s: float = cfg.quantity(1e-4, 2e-3, "s", "time step", default=1e-3)
    profiles_file: str = cfg.text("", "TOML with [profiles.inner] and [profiles.outer] tables "
                                  "(aptlab.road); empty: flat, or the scenario a simulated run carries")
    estimate_rate_hz: float = cfg.quantity(1.0, 1000.0, "Hz", "rate of the stored estimates", default=10.0)
    update: bool = cfg.flag(True, "before fusion, fit each trolley's damper rate and tyre stiffness "
                            "to its measured strokes (aptlab.twin.updating)")
    update_window_s: float = cfg.quantity(5.0, 3600.0, "s", "stretch of the run the update fits", default=30.0)


@dataclass(frozen=True)
class DamageSettings:
    """Load equivalency and pass rules (see :class:`aptlab.damage.LoadEquivalency`)."""

    method: str = cfg.choice("power", ("power", "aashto-flexible", "aashto-rigid"))
    exponent: float = cfg.quantity(1.0, 10.0, "-", "power-law exponent n", default=4.0)
    reference_axle_load_N: float = cfg.quantity(1e3, 1e6, "N", "power-law reference axle", default=80e3)
    structural_number: float = cfg.quantity(1.0, 10.0, "in", "AASHTO flexible SN", default=5.0)
    terminal_serviceability: float = cfg.quantity(1.5, 3.0, "-", "AASHTO pt", default=2.5)
    slab_thickness_in: float = cfg.quantity(6.0, 14.0, "in", "AASHTO rigid slab D", default=8.0)
    tyre_factor: float = cfg.quantity(0.1, 10.0, "-", "super single against duals", default=1.0)
    min_speed_mps: float = cfg.quantity(0.0, 50.0, "m/s", "slower counts as creeping", default=0.5)

    def equivalency(self) -> LoadEquivalency:
        return LoadEquivalency(method=self.method, n=self.exponent, reference_N=self.reference_axle_load_N,
                               sn=self.structural_number, pt=self.terminal_serviceability,
                               slab_thickness_m=self.slab_thickness_in * INCH,
                               tyre_factor=self.tyre_factor)


@dataclass(frozen=True)
class RecordingSettings:
    """How much of each run goes into its recording."""

    envelope_rate_hz: float = cfg.quantity(1.0, 1000.0, "Hz", "min/max envelope rate", default=25.0)
    rig_rate_hz: float = cfg.quantity(1.0, 100.0, "Hz", "3D rig frame rate", default=25.0)


@dataclass(frozen=True)
class RunSettings:
    """How the night runs."""

    workers: int = cfg.quantity(1, 64, "-", "local worker processes", default=2)
    lock_wait_s: float = cfg.quantity(0.0, 86400.0, "s", "wait for another nightly to finish", default=0.0)
    max_attempts: int = cfg.quantity(1, 10, "-", "tries of a run whose worker died", default=3)
    memory_GB: float = cfg.quantity(0.0, 1e5, "GB", "memory the night's runs may take together "
                                    "(0: what the machine has available when the night starts)", default=0.0)


@dataclass(frozen=True)
class RetentionSettings:
    """How long the store keeps each run's large, re-computable files (0: for ever).

    Applied at the end of every nightly (:func:`aptlab.nightly.apply_retention`). Nights
    are the distinct run dates of the store, newest first; a size limit keeps the newest
    files that fit. The catalog, the damage tables and every other table stay.
    """

    recordings_nights: int = cfg.quantity(0, 100_000, "nights", "keep the .rrd of the last N nights", default=30)
    recordings_max_GB: float = cfg.quantity(0.0, 1e6, "GB", "keep the newest .rrd files within", default=0.0)
    estimates_nights: int = cfg.quantity(0, 100_000, "nights", "keep the estimates of the last N nights",
                                         default=0)
    estimates_max_GB: float = cfg.quantity(0.0, 1e6, "GB", "keep the newest estimates within", default=0.0)


@dataclass(frozen=True)
class PipelineConfig:
    """A pipeline definition (``pipelines/nightly.toml``)."""

    stages: StageSettings = StageSettings()
    twin: TwinSettings = TwinSettings()
    damage: DamageSettings = DamageSettings()
    recording: RecordingSettings = RecordingSettings()
    run: RunSettings = RunSettings()
    retention: RetentionSettings = RetentionSettings()
    source: str = field(default="<defaults>", compare=False)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"format_version": PIPELINE_FORMAT_VERSION}
        for name in _PIPELINE_SECTIONS:
            out[name] = asdict(getattr(self, name))
        return out


_PIPELINE_SECTIONS = {"stages": StageSettings, "twin": TwinSettings, "damage": DamageSettings,
                      "recording": RecordingSettings, "run": RunSettings, "retention": RetentionSettings}


def pipeline_from_dict(data: Mapping[str, Any], source: str = "<dict>") -> PipelineConfig:
    """Validate a pipeline definition; every section is optional, every key checked."""
    cfg.reject_unknown(data, {"format_version", *_PIPELINE_SECTIONS}, source, "")
    version = data.get("format_version", PIPELINE_FORMAT_VERSION)
    if version != PIPELINE_FORMAT_VERSION:
        raise ConfigError(f"{source}: format_version = {version!r}; expected {PIPELINE_FORMAT_VERSION}")
    sections = {name: cfg.build(cls, data.get(name, {}), source, name)
                for name, cls in _PIPELINE_SECTIONS.items()}
    return PipelineConfig(**sections, source=source)


def load_pipeline(path: str | Path | None = None) -> PipelineConfig:
    """Read a pipeline definition; ``None`` gives the defaults."""
    if path is None:
        return PipelineConfig()
    return pipeline_from_dict(cfg.read_toml(path, "pipeline"), source=str(path))


# --- one run -----------------------------------------------------------------------------

@dataclass
class RunOutcome:
    """What processing one run gave: status, tables, timings, where the recording is."""

    source_path: str
    run_id: str
    facility_id: str
    run_date: str
    status: str                      # done, done_with_losses, failed
    reason: str | None = None
    tables: dict[str, pd.DataFrame] = field(default_factory=dict)
    timings_s: dict[str, float] = field(default_factory=dict)
    quality: dict[str, Any] = field(default_factory=dict)
    recording: str | None = None

    def summary(self) -> dict[str, Any]:
        """Everything but the tables: what crosses back from a worker."""
        out = asdict(self)
        out["tables"] = sorted(self.tables)
        return out


def ingest(path: str | Path) -> RunLog:
    """Read a run with salvage and its data-quality report."""
    from aptlab.logs.reader import read_run

    return read_run(path)


def _run_identity(runlog: RunLog, path: Path) -> tuple[str, str, str]:
    md = runlog.metadata
    run_id = safe_run_id(md.get("run_id") or path.stem, sanitise=True)
    facility_id = safe_run_id(md.get("facility_id") or "unknown", sanitise=True)
    start_ns = md.get("start_time_ns")
    try:
        start = int(start_ns) if start_ns is not None else (runlog.span_ns or (0, 0))[0]
    except ValueError:
        start = (runlog.span_ns or (0, 0))[0]
    date = time.strftime("%Y-%m-%d", time.gmtime(start / NS_PER_S))
    return run_id, facility_id, date


def _quality_summary(runlog: RunLog) -> dict[str, Any]:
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


def damage_tables(damage: DamageResult) -> dict[str, pd.DataFrame]:
    """The per-run damage tables the store keeps: the exact result (``damage_*``, which
    :func:`stored_damage` sums over runs) and the tables an engineer reads."""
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
                on_stage: Callable[[str], None] = lambda stage: None) -> RunOutcome:
    """Process one MCAP file into tables (and a recording in ``out_dir``).

    ``on_stage(name)`` is called as each stage of :data:`STAGES` the pipeline runs
    starts (a progress bar). Never raises for a bad file: an unreadable log or one
    without the signals damage needs gives ``status="failed"`` with its reason. Nor for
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

    outcome = RunOutcome(str(path), safe_run_id(path.stem, sanitise=True), "unknown",
                         time.strftime("%Y-%m-%d"), "done", timings_s=timings)
    try:
        _process_run(outcome, config, out_dir, facility, enter, t0, timings)
    except Exception as exc:                # not AptlabError: those are the file's, handled inside
        log.exception("%s: internal error in stage %s", path, stage[0])
        outcome.status, outcome.tables, outcome.recording = "failed", {}, None
        outcome.reason = f"internal error in stage {stage[0]}: {type(exc).__name__}: {exc}"[:500]
    timings.setdefault("total", time.perf_counter() - t0)       # the stages so far, of a failed run
    return outcome


def _process_run(outcome: RunOutcome, config: PipelineConfig, out_dir: str | Path | None,
                 facility: Facility | None, on_stage: Callable[[str], None], t0: float,
                 timings: dict[str, float]) -> None:
    """:func:`process_run`'s stages, filling in ``outcome``; raises only for faults of
    aptlab's own."""
    path = Path(outcome.source_path)
    on_stage("ingest")
    try:
        runlog = ingest(path)
    except AptlabError as exc:
        outcome.status, outcome.reason = "failed", str(exc)
        return
    timings["ingest"] = time.perf_counter() - t0
    outcome.run_id, outcome.facility_id, outcome.run_date = _run_identity(runlog, path)
    outcome.quality = _quality_summary(runlog)
    salvage = runlog.salvage
    if salvage is not None and not salvage.clean:
        outcome.status = "done_with_losses"
        outcome.reason = "; ".join(sorted({x.reason for x in salvage.lost}))[:500] or "read with losses"
    if not runlog.topics:
        outcome.status, outcome.reason = "failed", f"{path}: no data could be read"
        return
    facility = facility or runlog.facility or load_facility()
    try:
        models = model_stages(runlog, facility, config, timings, on_stage=on_stage)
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


@dataclass
class ModelOutputs:
    """What the twin, fusion and compare stages gave for one run (any may be None)."""

    modelled: RunLog | None = None
    estimated: RunLog | None = None
    fusion: Any = None              # aptlab.fusion.estimator.FusionResult
    comparison: Any = None          # aptlab.compare.Comparison
    twin_update: Any = None         # aptlab.twin.updating.TwinUpdate

    def tables(self, estimate_rate_hz: float) -> dict[str, pd.DataFrame]:
        """The tables the store keeps: decimated estimates, fusion's calibration and
        consistency, the comparison."""
        out: dict[str, pd.DataFrame] = {}
        if self.estimated is not None:
            out["estimates"] = _decimated_estimates(self.estimated, estimate_rate_hz)
        if self.fusion is not None:
            out["fusion"] = pd.DataFrame({"json": [json.dumps(self.fusion.summary(), default=float)]})
        if self.twin_update is not None and self.twin_update.fits:
            out["twin_update"] = pd.DataFrame(self.twin_update.to_dict()["trolleys"])
        if self.comparison is not None:
            out["compare_channels"] = self.comparison.channels
            out["compare_stations"] = self.comparison.stations
        return out


def run_twin(runlog: RunLog, facility: Facility, config: PipelineConfig, variations=(),
             duration_s: float | None = None) -> RunLog:
    """The twin's prediction of a run: its setpoints, its road (the scenario it carries, or
    the pipeline's ``[twin] profiles_file``), the model facility with ``variations``
    (:class:`aptlab.twin.TrolleyVariation`), over its first ``duration_s`` (None: all).
    It keeps the contact forces and the sensors the run logged: the twin's hub
    transducers on a trolley that has none would be a GB an hour that nothing reads."""
    from aptlab.twin.model_run import profiles_of, twin_of_run

    tables = None
    if config.twin.profiles_file:
        tables = cfg.read_toml(config.twin.profiles_file, "road profile").get("profiles", {})
    modelled = twin_of_run(runlog, facility, profiles_of(runlog, facility, tables), dt_s=config.twin.dt_s,
                           variations=variations, duration_s=duration_s)
    logged = set(runlog.topics) | set(runlog.skipped_topics)     # a partial read knows the rest
    modelled.topics = {name: top for name, top in modelled.topics.items()
                       if name in logged or name.startswith("/truth/") or name == SETPOINT}
    return modelled


def update_run_twin(runlog: RunLog, modelled: RunLog, facility: Facility, config: PipelineConfig):
    """The twin updated to the run's strokes (:func:`aptlab.twin.updating.update_twin`,
    ``modelled`` the nominal twin of the run), or None when ``[twin] update`` is off."""
    from aptlab.twin.updating import update_twin

    if not config.twin.update:
        return None
    return update_twin(runlog, facility.geometry.n_trolleys,
                       lambda v, d: run_twin(runlog, facility, config, v, d),
                       window_s=config.twin.update_window_s, baseline=modelled)


def fuse_run(runlog: RunLog, modelled: RunLog, facility: Facility, config: PipelineConfig,
             hide_hubs: tuple[int, ...] = (), update=None):
    """Fusion as the pipeline runs it: the twin updated to the run's strokes (if
    ``[twin] update``; ``update`` if already done), then the filter with the updated
    twin as prior. Returns the :class:`~aptlab.fusion.estimator.FusionResult` and the
    :class:`~aptlab.twin.updating.TwinUpdate` (None when not updated)."""
    from aptlab.fusion.estimator import fuse

    update = update if update is not None else update_run_twin(runlog, modelled, facility, config)
    if update is not None and update.modelled is not None:
        modelled = update.modelled
    rates = None
    if update is not None:                 # a trolley the nominal twin explains has its rates
        rates = {i: (0.0, 0.0) for i in update.consistent}
        rates.update({f.trolley: (f.log_sigma["spring_scale"], f.log_sigma["damper_scale"])
                      for f in update.fits})
    forces = None
    if update is not None:
        forces = {f"{f.trolley}/{s}/{a}": f.force_variance_N2(s, a)
                  for f in update.fits for s in SIDES for a in ("fx_N", "fy_N", "fz_N")}
    return fuse(runlog, modelled, facility, hide_hubs=hide_hubs, suspension_uncertainty=rates,
                twin_force_variance=forces), update


def _twin_job(path: str, config_dict: dict[str, Any]):
    """Worker entry of :func:`replay`: read only what the twin and its update need, run
    them; returns the nominal twin's run and the update (None if off or no fusion)."""
    from aptlab.logs.reader import read_run
    from aptlab.runlog import MAX_TROLLEYS, suspension_topic

    config = pipeline_from_dict(config_dict)
    strokes = [suspension_topic(i, s) for i in range(1, MAX_TROLLEYS + 1) for s in ("left", "right")]
    runlog = read_run(path, topics=[SETPOINT, SHAFT_STATE, *strokes], quality=False)
    facility = runlog.facility or load_facility()
    modelled = run_twin(runlog, facility, config)
    update = update_run_twin(runlog, modelled, facility, config) if config.stages.fusion else None
    return modelled, update


def model_stages(runlog: RunLog, facility: Facility, config: PipelineConfig,
                 timings: dict[str, float] | None = None, modelled: RunLog | None = None,
                 update=None, on_stage: Callable[[str], None] = lambda stage: None) -> ModelOutputs:
    """Twin (unless ``modelled`` already holds its run, and ``update`` its update),
    then fusion and compare, as the pipeline definition asks (``on_stage`` as for
    :func:`process_run`)."""
    timings = {} if timings is None else timings
    out = ModelOutputs()
    if not config.stages.twin:
        return out
    on_stage("twin")
    t = time.perf_counter()
    out.modelled = modelled if modelled is not None else run_twin(runlog, facility, config)
    timings["twin"] = time.perf_counter() - t
    if config.stages.compare:
        from aptlab.compare import compare_runs

        on_stage("compare")
        t = time.perf_counter()
        out.comparison = compare_runs(runlog, out.modelled, facility)
        out.modelled = without_wheel_moments(out.modelled)     # before fusion's peak
        timings["compare"] = time.perf_counter() - t
    if config.stages.fusion:
        on_stage("fusion")
        t = time.perf_counter()
        out.fusion, out.twin_update = fuse_run(runlog, out.modelled, facility, config, update=update)
        if out.twin_update is not None:   # the updated twin's run was fusion's prior only: an hour is GBs
            out.twin_update.modelled = None
        out.estimated = out.fusion.estimate
        out.estimated.add(runlog.topic(SHAFT_STATE))     # damage finds the passes by it
        timings["fusion"] = time.perf_counter() - t
    return out


WHEEL_MOMENTS = ("mx_Nm", "my_Nm", "mz_Nm")
"""Fields of the hub and contact topics that only compare reads of the twin's run."""


def without_wheel_moments(modelled: RunLog) -> RunLog:
    """The twin's run without the hub transducers' and contact patches' moments, which
    compare has compared and nothing after it reads (fusion and the recording use the
    forces): 32 of the twin's 110 arrays per sample, 1 GB an hour."""
    out = modelled.select(())
    out.topics = {name: Topic(name, top.t_ns, {k: v for k, v in top.fields.items() if k not in WHEEL_MOMENTS})
                  if parse_wheel_topic(name) is not None else top for name, top in modelled.topics.items()}
    return out


def _decimated_estimates(estimated: RunLog, rate_hz: float) -> pd.DataFrame:
    """The contact-force estimates at ``rate_hz`` (block means), one row per wheel and time."""
    frames = []
    for name, top in estimated.topics.items():
        wheel = parse_wheel_topic(name.replace("/estimate/", "/truth/"))
        if wheel is None or len(top) == 0:
            continue
        step = max(1, int(round(1e9 / rate_hz / max(1, np.median(np.diff(top.t_ns))))))
        n = len(top) // step * step
        frame = {"trolley": wheel[1], "side": wheel[2], "t_ns": top.t_ns[:n:step]}
        for k, v in top.fields.items():
            frame[k] = v[:n].reshape(-1, step).mean(axis=1)
        frames.append(pd.DataFrame(frame))
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def _findings_table(runlog: RunLog) -> pd.DataFrame:
    cols = ["topic", "field", "kind", "severity", "start_ns", "end_ns", "count", "value", "message"]
    if runlog.quality is None:
        return pd.DataFrame(columns=cols)
    return pd.DataFrame([asdict(f) for f in runlog.quality.findings], columns=cols).astype(
        {"start_ns": "Int64", "end_ns": "Int64", "value": "float64"})


def write_run_recording(runlog: RunLog, facility: Facility, damage: DamageResult | None, path: Path,
                        config: PipelineConfig, windows_ns: Iterable[tuple[int, int]] = (),
                        models: ModelOutputs | None = None):
    """The run's Rerun recording (:class:`aptlab.recording.RecordingInfo`), with the
    damage ring growing over 60 snapshots of the run."""
    from aptlab.recording import DamageTimeline, RecordingOptions, write_recording

    timeline = None
    span = runlog.span_ns
    if damage is not None and span is not None and damage.n_passes:
        snapshots = np.linspace(span[0], span[1], 60).astype(np.int64)
        timeline = DamageTimeline(**damage.timeline(snapshots))
    opts = RecordingOptions(envelope_rate_hz=config.recording.envelope_rate_hz,
                            rig_rate_hz=config.recording.rig_rate_hz,
                            full_rate_windows_ns=tuple(windows_ns))
    models = models or ModelOutputs()
    modelled = None
    if models.modelled is not None:
        from aptlab.align import aligned_runlog

        modelled = aligned_runlog(runlog, models.modelled)
    return write_recording(path, facility, runlog, modelled=modelled, estimated=models.estimated,
                           damage=timeline, options=opts)


def replay(path: str | Path, out: str | Path, config: PipelineConfig = PipelineConfig(), *,
           start_s: float | None = None, end_s: float | None = None, full_rate: bool = False):
    """One run into a Rerun recording at ``out``; returns its :class:`RecordingInfo`.

    ``start_s``/``end_s`` [s from the start of the run] give a full-rate window,
    ``full_rate`` the whole run at full rate.
    """
    path = Path(path)
    modelled = update = None
    if config.stages.twin:              # the twin and its update run in their own process during the ingest
        ctx = multiprocessing.get_context("forkserver")
        with cf.ProcessPoolExecutor(max_workers=1, mp_context=ctx) as pool:
            twin = pool.submit(_twin_job, str(path), config.to_dict())
            runlog = ingest(path)
            try:
                modelled, update = twin.result()
            except AptlabError as exc:   # no setpoints, say: the recording shows the rest
                log.warning("no twin in the recording: %s", exc)
    else:
        runlog = ingest(path)
    if not runlog.topics:
        raise InputError(f"{path}: no data could be read")
    span = runlog.span_ns
    facility = runlog.facility or load_facility()
    windows: list[tuple[int, int]] = []
    if full_rate:
        windows = [(span[0], span[1] + 1)]
    elif start_s is not None or end_s is not None:
        lo = span[0] + int(round((start_s or 0.0) * NS_PER_S))
        hi = span[1] + 1 if end_s is None else span[0] + int(round(end_s * NS_PER_S))
        if hi <= lo:
            raise InputError(f"--from {start_s} --to {end_s}: the window is empty")
        windows = [(lo, hi)]
    if modelled is None:
        config = replace(config, stages=replace(config.stages, twin=False))
    models = model_stages(runlog, facility, config, modelled=modelled, update=update)
    source_log, source = (models.estimated, "fused") if models.estimated is not None else (runlog, "hub")
    try:
        damage = damage_from_runlog(source_log, facility, source=source,
                                    equivalency=config.damage.equivalency(),
                                    min_speed_mps=config.damage.min_speed_mps)
    except InputError as exc:          # no wheel forces at all: the recording shows the rest
        log.warning("no damage in the recording: %s", exc)
        damage = None
    return write_run_recording(runlog, facility, damage, Path(out), config, windows, models)


def pooled_without_hubs(table: pd.DataFrame) -> dict[str, dict[str, float]]:
    """Per axis, an :func:`evaluate_run` table's wheels without hub transducers pooled:
    the coverages' and NEES' means, the error over sigma's RMS, the wheels' count. One
    run holds one draw of the twin update's error per trolley, so a single wheel's
    coverage says less than the pool's."""
    pooled = {}
    for axis in ("fz_N", "fy_N", "fx_N") if len(table) else ():
        g = table[~table["hub"] & (table["axis"] == axis)]
        if len(g):
            pooled[axis] = {"coverage_2sigma": float(g["coverage_2sigma"].mean()),
                            "peak_coverage_2sigma": float(g["peak_coverage_2sigma"].mean()),
                            "error_over_sigma": float(np.sqrt(np.mean(g["error_over_sigma"] ** 2))),
                            "nees": float(g["nees"].mean()), "wheels": int(len(g))}
    return pooled


def evaluation_over_runs(tables: Sequence[pd.DataFrame]) -> pd.DataFrame:
    """Each wheel and axis of several runs' :func:`evaluate_run` tables, over the runs.

    A 2-sigma interval's coverage is a frequency over repetitions [1]_ (sec 5.4): where
    a run's largest error is a constant of that run (the twin update's factors, fitted
    once per run), the share of one run's time inside the band is decided by that
    constant's one draw, and only the runs together say whether the interval holds what
    it states (docs/fusion.md: class C, seven runs, 0.67-1.00 per run and 0.93-0.99 over
    them). The samples of all runs are pooled: coverages and NEES as their means weighted
    by the samples (the peak loads' by theirs), the error's and the sigma's RMS over all
    samples and their ratio; ``runs`` counts the runs that have the wheel.

    .. [1] Y. Bar-Shalom, X. R. Li, T. Kirubarajan, "Estimation with Applications to
       Tracking and Navigation", Wiley 2001.
    """
    rows = []
    for (trolley, side, axis, hub), g in pd.concat(list(tables)).groupby(
            ["trolley", "side", "axis", "hub"], sort=False):
        n, n_peak = g["samples"].to_numpy(float), g["peak_samples"].to_numpy(float)
        error = float(np.sqrt(np.average(g["error_rms_N"] ** 2, weights=n)))
        sigma = float(np.sqrt(np.average(g["sigma_rms_N"] ** 2, weights=n)))
        rows.append({"trolley": trolley, "side": side, "axis": axis, "hub": bool(hub), "runs": len(g),
                     "coverage_2sigma": float(np.average(g["coverage_2sigma"], weights=n)),
                     "peak_coverage_2sigma": float(np.average(g["peak_coverage_2sigma"], weights=n_peak))
                     if n_peak.sum() > 0 else float("nan"),
                     "error_rms_N": error, "sigma_rms_N": sigma, "error_over_sigma": error / sigma,
                     "nees": float(np.average(g["nees"], weights=n)),
                     "samples": int(n.sum()), "peak_samples": int(n_peak.sum())})
    return pd.DataFrame(rows)


def modelled_run(path: str | Path, config: PipelineConfig = PipelineConfig()) -> tuple[RunLog, RunLog, Facility]:
    """A run and the twin's prediction of it: (measured, modelled, facility)."""
    runlog = ingest(path)
    if not runlog.topics:
        raise InputError(f"{path}: no data could be read")
    facility = runlog.facility or load_facility()
    return runlog, run_twin(runlog, facility, config), facility


PEAK_SHARE = 0.05
"""Share of a wheel's samples with the largest loads (furthest from its mean) whose
coverage :func:`evaluate_run` reports beside the run's: with the damage growing as the
fourth power of the load, the estimate's sigma must hold there most of all."""


def evaluate_run(path: str | Path, config: PipelineConfig = PipelineConfig(), *,
                 hide_hubs: tuple[int, ...] = (), skip_s: float = 1.0,
                 figures_dir: str | Path | None = None) -> tuple[pd.DataFrame, dict]:
    """Fusion of a simulated run against its truth topics, per wheel and axis.

    Returns the table and a summary (the filter's consistency, the twin update). The
    table has the RMS errors, normalised (fz by the static wheel load, fy and fx by
    their RMS), of the fused estimate and of the baselines computed alike: the twin
    alone (the model facility), the sensors alone
    (:func:`~aptlab.fusion.estimator.sensor_estimate`), the updated twin alone; the
    2-sigma coverage, over the run and at the :data:`PEAK_SHARE` largest loads (those
    that make the damage), the error's RMS over the stated sigma's and the NEES (the
    mean of the squared error over the variance, 1 for a consistent estimate: [1]_ sec
    5.4). The summary pools these per axis over the wheels without hub transducers (the
    coverages' and NEES' means, the ratio's RMS). The first ``skip_s`` seconds (the
    filter's start) are left out. ``figures_dir`` gets each wheel's fz and fy error in its
    2-sigma band (:func:`~aptlab.fusion.figures.write_error_bands`).

    .. [1] Y. Bar-Shalom, X. R. Li, T. Kirubarajan, "Estimation with Applications to
       Tracking and Navigation", Wiley 2001.
    """
    from aptlab.fusion.consistency import coverage, nees_mean
    from aptlab.fusion.estimator import sensor_estimate
    from aptlab.runlog import truth_contact_topic

    runlog, modelled, facility = modelled_run(path, config)
    if not any(n.startswith("/truth/") for n in runlog.topics):
        raise InputError(f"{path}: no /truth/ topics: evaluate needs a simulated run")
    result, update = fuse_run(runlog, modelled, facility, config, hide_hubs)
    sensors = sensor_estimate(runlog, result.calibration, facility, hide_hubs)
    updated = update.modelled if update is not None and update.modelled is not None else None
    static = facility.trolley.static_load_N / 2
    rows = []

    def nrmse(e: np.ndarray, scale: float) -> float:
        return float(np.sqrt(np.mean(e**2)) / scale) if np.all(np.isfinite(e)) else float("nan")

    for name, est in result.estimate.topics.items():
        wheel = parse_wheel_topic(name.replace("/estimate/", "/truth/"))
        truth = runlog.topics.get(truth_contact_topic(wheel[1], wheel[2]))
        if truth is None:
            continue
        keep = est.t_ns >= est.t_ns[0] + int(skip_s * NS_PER_S)
        t = est.t_ns[keep]
        hub = runlog.topics.get(f"/trolley/{wheel[1]}/hub/{wheel[2]}")
        sens = sensors.topic(name).fields
        for axis in ("fz_N", "fy_N", "fx_N"):
            x = np.interp(t, truth.t_ns, truth.fields[axis])
            scale = static if axis == "fz_N" else float(np.sqrt(np.mean(x**2)))
            row = {"trolley": wheel[1], "side": wheel[2], "axis": axis, "hub": hub is not None
                   and wheel[1] not in hide_hubs, "scale_N": scale,
                   "fused_nrmse": nrmse(est.fields[axis][keep] - x, scale)}
            for label, log_ in (("twin", modelled), ("updated_twin", updated)):
                if log_ is not None:
                    tw = log_.topic(truth_contact_topic(wheel[1], wheel[2]))
                    row[f"{label}_nrmse"] = nrmse(np.interp(t, tw.t_ns, tw.fields[axis]) - x, scale)
            row["sensors_nrmse"] = nrmse(sens[axis][keep] - x, scale) if axis in sens else float("nan")
            y, var = est.fields[axis][keep], est.fields[f"{axis}_sigma"][keep] ** 2
            load = np.abs(x - x.mean())
            peak = load >= np.quantile(load, 1.0 - PEAK_SHARE)
            row["coverage_2sigma"] = coverage(y, var, x)
            row["peak_coverage_2sigma"] = coverage(y[peak], var[peak], x[peak])
            row["error_rms_N"] = float(np.sqrt(np.mean((y - x) ** 2)))
            row["sigma_rms_N"] = float(np.sqrt(np.mean(var)))
            row["error_over_sigma"] = row["error_rms_N"] / row["sigma_rms_N"]
            row["nees"] = nees_mean(y, var, x)
            row["samples"], row["peak_samples"] = int(len(t)), int(peak.sum())
            rows.append(row)
    table = pd.DataFrame(rows)
    summary = {"consistency": result.consistency.to_dict(), "pooled_without_hubs": pooled_without_hubs(table),
               "twin_update": update.to_dict() if update is not None else None}
    if figures_dir is not None:
        from aptlab.fusion.figures import write_error_bands

        hubs = {int(r["trolley"]) for r in rows if r["hub"]}
        write_error_bands(runlog, result.estimate, figures_dir, hubs, skip_s)
    return table, summary
