"""A run's Rerun recording: written by the pipeline, or replayed from its log alone."""

from __future__ import annotations

import concurrent.futures as cf
import logging
import multiprocessing
from dataclasses import replace
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from aptlab.damage import DamageResult, damage_from_runlog
from aptlab.errors import AptlabError, InputError
from aptlab.facility import Facility, load_facility
from aptlab.pipeline.config import PipelineConfig, pipeline_from_dict
from aptlab.pipeline.models import TABLE_SUFFIXES, ModelOutputs, ingest, model_stages, run_twin, update_run_twin
from aptlab.runlog import MAX_TROLLEYS, SETPOINT, SHAFT_STATE, SIDES, RunLog, suspension_topic
from aptlab.units import NS_PER_S

log = logging.getLogger(__name__)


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
    """One run into a Rerun recording at ``out``; returns its :class:`~aptlab.recording.RecordingInfo`.

    ``start_s``/``end_s`` [s from the start of the run] give a full-rate window,
    ``full_rate`` the whole run at full rate.
    """
    path = Path(path)
    modelled = update = None
    if config.stages.twin:              # the twin and its update run in their own process during the ingest
        ctx = multiprocessing.get_context("forkserver")
        with cf.ProcessPoolExecutor(max_workers=1, mp_context=ctx) as pool:
            twin = pool.submit(_twin_job, str(path), config.to_dict())
            runlog = ingest(path, config.ingest.map)
            try:
                modelled, update = twin.result()
            except AptlabError as exc:   # no setpoints, say: the recording shows the rest
                log.warning("no twin in the recording: %s", exc)
    else:
        runlog = ingest(path, config.ingest.map)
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
        if lo > span[1] or hi <= span[0]:
            raise InputError(f"--from {start_s} --to {end_s}: the window is outside the run, which "
                             f"lasts {(span[1] - span[0]) / NS_PER_S:.1f} s")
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


def _twin_job(path: str, config_dict: dict[str, Any]):
    """Worker entry of :func:`replay`: read only what the twin and its update need, run
    them; returns the nominal twin's run and the update (None if off or no fusion)."""
    from aptlab.logs.channelmap import load_channel_map
    from aptlab.logs.reader import read_run

    config = pipeline_from_dict(config_dict)
    strokes = [suspension_topic(i, s) for i in range(1, MAX_TROLLEYS + 1) for s in SIDES]
    if Path(path).suffix.lower() in TABLE_SUFFIXES:        # an export: read whole, through its map
        runlog = ingest(path, config.ingest.map)
    else:
        runlog = read_run(path, topics=[SETPOINT, SHAFT_STATE, *strokes], quality=False,
                          channel_map=load_channel_map(config.ingest.map) if config.ingest.map else None)
    facility = runlog.facility or load_facility()
    modelled = run_twin(runlog, facility, config)
    update = update_run_twin(runlog, modelled, facility, config) if config.stages.fusion else None
    return modelled, update
