"""The stages that model one run: the twin, compare against it, fusion with it as prior.

Each run starts from :func:`ingest`; :func:`model_stages` runs the others in order, as
the pipeline definition asks.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
import pandas as pd

from aptlab import config as cfg
from aptlab.errors import InputError
from aptlab.facility import Facility, load_facility
from aptlab.pipeline.config import PipelineConfig
from aptlab.runlog import (SETPOINT, SHAFT_STATE, SIDES, RunLog, Topic, is_truth_topic, parse_estimate_topic,
                           parse_wheel_topic)


TABLE_SUFFIXES = (".csv", ".mf4", ".mdf")
"""Files read as tables (CSV and ASAM MDF4 exports) through a channel map's columns."""


def ingest(path: str | Path, channel_map: str = "") -> RunLog:
    """Read a run with salvage and its data-quality report; ``channel_map`` (a map file,
    docs/log-format.md section 13) reads foreign channels, and CSV or MDF4 exports by
    its ``[[column]]`` entries."""
    from aptlab.logs.channelmap import load_channel_map
    from aptlab.logs.reader import read_run

    cmap = load_channel_map(channel_map) if channel_map else None
    if Path(path).suffix.lower() in TABLE_SUFFIXES:
        from aptlab.logs.importing import read_table

        if cmap is None:
            raise InputError(f"{path}: a CSV or MDF4 export is read through a channel map's [[column]] "
                             "entries: give one with --map or [ingest] map")
        return read_table(path, cmap)
    return read_run(path, channel_map=cmap)


def twin_input_missing(runlog: RunLog) -> str | None:
    """Why the twin cannot model this run (None if it can): it follows the run's
    setpoints from its shaft angle at the start."""
    setpoints = runlog.topics.get(SETPOINT)
    if setpoints is None or len(setpoints) == 0:
        return f"no {SETPOINT} samples: the twin needs the run's setpoints"
    shaft = runlog.topics.get(SHAFT_STATE)
    if shaft is None or len(shaft) == 0 or "angle_rad" not in shaft.fields:
        return f"no {SHAFT_STATE} angle_rad samples: the twin needs the run's shaft angle"
    return None


@dataclass
class ModelOutputs:
    """What the twin, fusion and compare stages gave for one run (any may be None), and
    the stages the run lacked the signals for (``skipped``: stage -> why)."""

    modelled: RunLog | None = None
    estimated: RunLog | None = None
    fusion: Any = None              # aptlab.fusion.estimator.FusionResult
    comparison: Any = None          # aptlab.compare.Comparison
    twin_update: Any = None         # aptlab.twin.updating.TwinUpdate
    skipped: dict[str, str] = field(default_factory=dict)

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
             duration_s: float | None = None, cache: bool = True) -> RunLog:
    """The twin's prediction of a run: its setpoints, its road (the scenario it carries, or
    the pipeline's ``[twin] profiles_file``), the model facility with ``variations``
    (:class:`aptlab.twin.TrolleyVariation`), over its first ``duration_s`` (None: all);
    with ``cache``, a steady revolution is taken from (or kept in) ``[twin] cache_dir``.
    It keeps the contact forces and the sensors the run logged: the twin's hub
    transducers on a trolley that has none would be a GB an hour that nothing reads."""
    from aptlab.twin.model_run import twin_of_run

    modelled = twin_of_run(runlog, facility, twin_profiles(runlog, facility, config), dt_s=config.twin.dt_s,
                           variations=variations, duration_s=duration_s,
                           cache_dir=(config.twin.cache_dir or None) if cache else None)
    logged = set(runlog.topics) | set(runlog.skipped_topics)     # a partial read knows the rest
    modelled.topics = {name: top for name, top in modelled.topics.items()
                       if name in logged or is_truth_topic(name) or name == SETPOINT}
    return modelled


def twin_profiles(runlog: RunLog, facility: Facility, config: PipelineConfig) -> dict:
    """The road the twin of a run drives: its scenario's, or the pipeline's ``[twin] profiles_file``."""
    from aptlab.twin.model_run import profiles_of

    tables = None
    if config.twin.profiles_file:
        tables = cfg.read_toml(config.twin.profiles_file, "road profile").get("profiles", {})
    return profiles_of(runlog, facility, tables)


def update_run_twin(runlog: RunLog, modelled: RunLog, facility: Facility, config: PipelineConfig,
                    warm: Mapping[str, Any] | None = None):
    """The twin updated to the run's strokes (:func:`aptlab.twin.updating.update_twin`,
    ``modelled`` the nominal twin of the run), or None when ``[twin] update`` is off.

    ``warm`` is the rig state an earlier run of the same facility left
    (:meth:`~aptlab.twin.updating.RigState.to_dict` with its ``facility_sha256``): the
    update starts from it when the run's facility model is the same. With ``[twin]
    update_fit = "space-mapping"`` and a held operating point the fit runs on the
    trolleys' vertical model (:class:`aptlab.twin.surrogate.LapRuns`): its few full twin
    runs are cached (``[twin] cache_dir``), and the twin of the whole run reuses the last
    one's revolution; the finite-difference fit caches only the whole run."""
    from aptlab.twin.surrogate import LapRuns, VerticalModel
    from aptlab.twin.updating import RigState, operating_point, update_twin

    if not config.twin.update:
        return None
    state = (RigState.from_dict(warm) if warm is not None
             and warm.get("facility_sha256") == facility_sha256(facility) else None)
    point = operating_point(runlog)
    lap_runs = None if point is None or config.twin.update_fit != "space-mapping" else LapRuns(VerticalModel.of_facility(facility), facility,
                                                  twin_profiles(runlog, facility, config), point[0],
                                                  config.twin.dt_s)
    return update_twin(runlog, facility.geometry.n_trolleys,
                       lambda v, d: run_twin(runlog, facility, config, v, d, cache=d is None or lap_runs is not None),
                       window_s=config.twin.update_window_s, baseline=modelled, warm=state, lap_runs=lap_runs)


def facility_sha256(facility: Facility) -> str:
    """Content hash of a facility model: a rig state holds for the model it was fitted to."""
    return hashlib.sha256(json.dumps(facility.to_dict(), sort_keys=True, default=repr).encode()).hexdigest()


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


def model_stages(runlog: RunLog, facility: Facility, config: PipelineConfig,
                 timings: dict[str, float] | None = None, modelled: RunLog | None = None,
                 update=None, on_stage: Callable[[str], None] = lambda stage: None,
                 warm: Mapping[str, Any] | None = None) -> ModelOutputs:
    """Twin (unless ``modelled`` already holds its run, and ``update`` its update),
    then compare and fusion, as the pipeline definition asks (``on_stage`` as for
    :func:`process_run`; ``warm`` as for :func:`update_run_twin`). A run the twin cannot
    model (:func:`twin_input_missing`) skips the three: the outputs say why."""
    timings = {} if timings is None else timings
    out = ModelOutputs()
    if not config.stages.twin:
        return out
    missing = twin_input_missing(runlog) if modelled is None else None
    if missing is not None:
        out.skipped = {"twin": missing, **{stage: "needs the twin" for stage in ("compare", "fusion")
                                           if getattr(config.stages, stage)}}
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
        if update is None:
            update = update_run_twin(runlog, out.modelled, facility, config, warm)
            timings["twin_update"] = time.perf_counter() - t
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
        wheel = parse_estimate_topic(name)
        if wheel is None or len(top) == 0:
            continue
        step = max(1, int(round(1e9 / rate_hz / max(1, np.median(np.diff(top.t_ns))))))
        n = len(top) // step * step
        frame = {"trolley": wheel[0], "side": wheel[1], "t_ns": top.t_ns[:n:step]}
        for k, v in top.fields.items():
            frame[k] = v[:n].reshape(-1, step).mean(axis=1)
        frames.append(pd.DataFrame(frame))
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def modelled_run(path: str | Path, config: PipelineConfig = PipelineConfig()) -> tuple[RunLog, RunLog, Facility]:
    """A run and the twin's prediction of it: (measured, modelled, facility)."""
    runlog = ingest(path, config.ingest.map)
    if not runlog.topics:
        raise InputError(f"{path}: no data could be read")
    facility = runlog.facility or load_facility()
    return runlog, run_twin(runlog, facility, config), facility
