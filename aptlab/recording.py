"""A run as a Rerun recording (.rrd): the only module that imports rerun.

What goes in:

- ``/rig``: the facility in 3D (track with its two wheel paths, shaft, arms, trolleys,
  wheels), turned by the measured shaft angle through one animated transform; the
  contact-patch loads as arrows pressing on the pavement; the pavement stations as a
  ring coloured by cumulative ESAL, growing with the passes.
- ``/signals``: time series per wheel (fz, fy, fx) measured at the hub, modelled by the
  twin, estimated by fusion with its 2-sigma band, and the simulator's truth where the
  log has it; tie rods; shaft speed, torque and bearing moments; setpoints.
- ``/damage``: cumulative ESAL per station (bar charts per wheel path) and the load
  spectrum.
- ``/quality``: the data-quality findings as log lines at their time.
- An embedded blueprint with tabs: overview, one per trolley, shaft, damage, quality.

Long runs go in as a min/max envelope at ``envelope_rate_hz`` (two lines per series:
every peak survives, since peaks are damage) with full-rate detail inside chosen
windows, where each row is one sample (min = max). The sources of one quantity
(measured, modelled, estimated with its band, truth) share one entity and one row per
time, which divides the per-row cost of the file. Everything is logged with
``send_columns`` on an exact ``timestamp`` timeline (int64 ns as datetime64[ns]).
"""

from __future__ import annotations

import uuid
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Sequence

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from aptlab.facility import Facility
from aptlab.hubload import hub_contact_topics
from aptlab.runlog import (SETPOINT, SHAFT_STATE, SIDES, RunLog, estimate_topic, hub_topic,
                           tie_rod_topic, truth_contact_topic)

TIMELINE = "time"
APPLICATION_ID = "aptlab_replay"
AXES = ("fz_N", "fy_N", "fx_N")
SOURCE_COLORS = {                      # measured, modelled, estimated, truth
    "measured": (31, 119, 180),
    "modelled": (255, 127, 14),
    "estimated": (44, 160, 44),
    "estimated_2sigma": (44, 160, 44),
    "truth": (120, 120, 120),
}
SEVERITY_LEVELS = {"info": "INFO", "warning": "WARN", "error": "ERROR", "critical": "CRITICAL"}


@dataclass(frozen=True)
class DamageTimeline:
    """Cumulative damage for the recording, sampled at ``t_ns`` (K,) [ns].

    ``esal_inner``, ``esal_outer``: (K, n_stations) cumulative ESAL per station of the
    inner (left) and outer (right) wheel path; ``spectrum_kN`` the bin centres [kN] and
    ``spectrum_counts`` the axle passes per bin over the run.
    """

    t_ns: np.ndarray
    esal_inner: np.ndarray
    esal_outer: np.ndarray
    spectrum_kN: np.ndarray | None = None
    spectrum_counts: np.ndarray | None = None


@dataclass(frozen=True)
class RecordingOptions:
    """How much goes in: envelope rate, 3D frame rate, full-rate windows, arrow scale."""

    envelope_rate_hz: float = 25.0
    rig_rate_hz: float = 25.0
    full_rate_windows_ns: Sequence[tuple[int, int]] = ()
    force_arrow_m_per_N: float = 1.2 / 60e3
    name: str | None = None


@dataclass
class RecordingInfo:
    """What was written: the file, its size, the entities and the rows per entity."""

    path: Path
    size_bytes: int
    rows: dict[str, int] = field(default_factory=dict)

    @property
    def entities(self) -> list[str]:
        return sorted(self.rows)


def envelope(t_ns: np.ndarray, values: np.ndarray, bin_ns: int,
             full_windows: Sequence[tuple[int, int]] = (),
             origin_ns: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Min/max envelope of ``values`` over bins of ``bin_ns`` [ns]; full rate inside windows.

    Bins start at ``origin_ns`` (default: the first sample), so series of one run share
    their row times; a row's time is its bin's start. Windows ``[start, end)`` are widened
    to whole bins, and inside them every sample is a row of its own (min = max = the
    sample). NaN-aware: a bin of NaN only gives NaN. Returns row times [ns] and (n, 2).
    """
    t = np.asarray(t_ns, dtype=np.int64)
    v = np.asarray(values, dtype=float)
    if t.size == 0:
        return t, np.empty((0, 2))
    bin_ns = max(1, int(bin_ns))
    origin = int(t[0]) if origin_ns is None else int(origin_ns)
    key = (t - origin) // bin_ns
    full = np.zeros(t.size, dtype=bool)
    for start, end in full_windows:
        k0, k1 = (int(start) - origin) // bin_ns, -((origin - int(end)) // bin_ns)
        full |= (key >= k0) & (key < k1)
    row_t = np.where(full, t, origin + key * bin_ns)
    # a full-rate sample is a bin of its own: give it a unique key past every bin key
    key = np.where(full, key.max() + 1 + np.arange(t.size), key)
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    with np.errstate(invalid="ignore"):
        lo = np.fmin.reduceat(v, starts)
        hi = np.fmax.reduceat(v, starts)
    return row_t[starts], np.column_stack([lo, hi])


def merge_rows(parts: Sequence[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Columns of several series on the union of their row times, NaN where one has none."""
    times = np.unique(np.concatenate([t for t, _ in parts]))
    out = np.full((times.size, sum(v.shape[1] for _, v in parts)), np.nan)
    col = 0
    for t, v in parts:
        out[np.searchsorted(times, t), col:col + v.shape[1]] = v
        col += v.shape[1]
    return times, out


class _Writer:
    """Holds the stream and counts rows per entity."""

    def __init__(self, path: Path, blueprint: rrb.Blueprint, name: str) -> None:
        self.rec = rr.RecordingStream(APPLICATION_ID, recording_id=str(uuid.uuid4()))
        self.rec.save(str(path), default_blueprint=blueprint)
        self.rec.set_log_time_enabled(False)
        self.rec.send_recording_name(name)
        self.rows: dict[str, int] = {}

    def static(self, entity: str, archetype) -> None:
        self.rec.log(entity, archetype, static=True)
        self.rows.setdefault(entity, 0)

    def columns(self, entity: str, t_ns: np.ndarray, columns) -> None:
        if len(t_ns) == 0:
            return
        times = np.asarray(t_ns, dtype=np.int64).astype("datetime64[ns]")
        self.rec.send_columns(entity, indexes=[rr.TimeColumn(TIMELINE, timestamp=times)],
                              columns=columns)
        self.rows[entity] = self.rows.get(entity, 0) + len(t_ns)

    def series(self, entity: str, sources: Sequence[tuple[str, np.ndarray, np.ndarray, tuple]],
               opts: RecordingOptions, origin_ns: int, band: tuple | None = None) -> None:
        """Several sources of one quantity in one entity: a (min, max) pair of lines per
        source (label, t_ns, values, colour), and optionally a 2-sigma band (t_ns, mean,
        sigma); one row per time for all of them, so the per-row cost is shared."""
        bin_ns = int(1e9 / opts.envelope_rate_hz)
        parts, names, colors, widths = [], [], [], []
        for label, t, v, color in sources:
            parts.append(envelope(t, v, bin_ns, opts.full_rate_windows_ns, origin_ns))
            names += [f"{label} min", f"{label} max"]
            colors += [color, color]
            widths += [1.0, 1.0]
        if band is not None:
            t, mean, sigma = band
            tb, lo = envelope(t, mean - 2.0 * sigma, bin_ns, opts.full_rate_windows_ns, origin_ns)
            _, hi = envelope(t, mean + 2.0 * sigma, bin_ns, opts.full_rate_windows_ns, origin_ns)
            parts.append((tb, np.column_stack([lo[:, 0], hi[:, 1]])))
            names += ["-2 sigma", "+2 sigma"]
            faint = (*SOURCE_COLORS["estimated_2sigma"], 110)
            colors += [faint, faint]
            widths += [0.5, 0.5]
        if not parts:
            return
        times, values = merge_rows(parts)
        self.static(entity, rr.SeriesLines(colors=colors, names=names, widths=widths))
        self.columns(entity, times, rr.Scalars.columns(scalars=values))

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()


def write_recording(path: str | Path, facility: Facility, measured: RunLog,
                    modelled: RunLog | None = None, estimated: RunLog | None = None,
                    damage: DamageTimeline | None = None,
                    options: RecordingOptions = RecordingOptions()) -> RecordingInfo:
    """Write one run as a Rerun recording at ``path``; return what was written.

    ``measured`` is the ingested log (it may carry the simulator's truth topics),
    ``modelled`` the twin's log of the same run (same topics), ``estimated`` fusion's
    contact estimates (topics from :func:`estimate_topic`), ``damage`` cumulative
    ESAL per station over time. The measured wheel forces are shown at the contact patch,
    as the others are: the hub's with the wheel below it added (:mod:`aptlab.hubload`).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    n = facility.geometry.n_trolleys
    name = options.name or measured.run_id or path.stem
    w = _Writer(path, blueprint(facility, has_damage=damage is not None), name)
    origin = (measured.span_ns or (0, 0))[0]
    at_contact = replace(measured, topics=hub_contact_topics(measured, facility))
    try:
        _log_rig(w, facility, at_contact, estimated, options)
        for i in range(1, n + 1):
            for side in SIDES:
                _log_wheel(w, i, side, at_contact, modelled, estimated, options, origin)
            _log_topic_fields(w, f"/signals/trolley{i}/tie_rod", tie_rod_topic(i),
                              ("displacement_m", "force_N"), measured, modelled, options, origin)
        _log_topic_fields(w, "/signals/shaft", SHAFT_STATE,
                          ("speed_radps", "torque_Nm", "mx_Nm", "my_Nm"), measured, modelled, options, origin)
        _log_setpoints(w, measured)
        if damage is not None:
            _log_damage(w, facility, damage)
        _log_quality(w, measured)
    finally:
        w.close()
    return RecordingInfo(path, path.stat().st_size, w.rows)


def _topic(log: RunLog | None, name: str):
    return None if log is None else log.topics.get(name)


def _log_wheel(w: _Writer, i: int, side: str, measured: RunLog, modelled: RunLog | None,
               estimated: RunLog | None, opts: RecordingOptions, origin_ns: int) -> None:
    """``/signals/trolley{i}/{side}/{axis}``: measured (hub), modelled (twin), estimated
    (fusion) with its 2-sigma band, and truth where the log has it."""
    base = f"/signals/trolley{i}/{side}"
    tops = [
        ("measured", _topic(measured, hub_topic(i, side))),
        ("modelled", _topic(modelled, truth_contact_topic(i, side)) or _topic(modelled, hub_topic(i, side))),
        ("estimated", _topic(estimated, estimate_topic(i, side))),
        ("truth", _topic(measured, truth_contact_topic(i, side))),
    ]
    shade = 1.0 if side == SIDES[0] else 0.6           # the right (outer) wheel a shade darker
    for axis in AXES:
        sources = [(f"{side} {label}", top.t_ns, top.fields[axis], _shade(SOURCE_COLORS[label], shade))
                   for label, top in tops if top is not None and axis in top.fields]
        est = tops[2][1]
        band = None
        if est is not None and f"{axis}_sigma" in est.fields:
            band = (est.t_ns, est.fields[axis], est.fields[f"{axis}_sigma"])
        w.series(f"{base}/{axis}", sources, opts, origin_ns, band)


def _shade(color: tuple[int, ...], factor: float) -> tuple[int, ...]:
    return tuple(int(c * factor) for c in color)


def _log_topic_fields(w: _Writer, base: str, topic: str, fields: Sequence[str], measured: RunLog,
                      modelled: RunLog | None, opts: RecordingOptions, origin_ns: int) -> None:
    """``base/{field}``: the measured and the modelled field in one entity."""
    tops = [(label, _topic(log, topic)) for label, log in (("measured", measured), ("modelled", modelled))]
    for f in fields:
        sources = [(label, top.t_ns, top.fields[f], SOURCE_COLORS[label])
                   for label, top in tops if top is not None and f in top.fields]
        w.series(f"{base}/{f}", sources, opts, origin_ns)


def _log_setpoints(w: _Writer, measured: RunLog) -> None:
    top = _topic(measured, SETPOINT)
    if top is None or len(top) == 0:
        return
    end = measured.span_ns
    for f, values in top.fields.items():
        entity = f"/signals/setpoint/{f}"
        w.static(entity, rr.SeriesLines(colors=[(148, 103, 189)], names=[f], widths=[2.0]))
        # a setpoint holds until the next one: draw it as steps up to the end of the run
        t = np.repeat(top.t_ns, 2)[1:]
        v = np.repeat(values, 2)[:-1]
        if end is not None and end[1] > top.t_ns[-1]:
            t, v = np.r_[t, end[1]], np.r_[v, values[-1]]
        w.columns(entity, t, rr.Scalars.columns(scalars=v))


def _log_quality(w: _Writer, measured: RunLog) -> None:
    q = measured.quality
    findings = [] if q is None else [f for f in q.findings if f.start_ns is not None]
    lost = [] if measured.salvage is None else [x for x in measured.salvage.lost if x.start_ns is not None]
    if not findings and not lost:
        return
    t = [f.start_ns for f in findings] + [x.start_ns for x in lost]
    text = [f"{f.topic} {f.field or ''} {f.kind}: {f.message}".replace("  ", " ") for f in findings]
    text += [f"lost {x.topic or 'data'}: {x.reason}" for x in lost]
    level = [SEVERITY_LEVELS.get(f.severity, "INFO") for f in findings] + ["ERROR"] * len(lost)
    order = np.argsort(np.asarray(t, dtype=np.int64), kind="stable")
    w.columns("/quality/findings", np.asarray(t, dtype=np.int64)[order],
              rr.TextLog.columns(text=[text[k] for k in order], level=[level[k] for k in order]))


# --- 3D --------------------------------------------------------------------------------------

def _circle(radius_m: float, n: int = 361, z_m: float = 0.005) -> np.ndarray:
    a = np.linspace(0.0, 2 * np.pi, n)
    return np.column_stack([radius_m * np.cos(a), radius_m * np.sin(a), np.full(n, z_m)])


def _log_rig(w: _Writer, fac: Facility, measured: RunLog, estimated: RunLog | None,
             opts: RecordingOptions) -> None:
    g, tyre = fac.geometry, fac.tyre
    R, half_track, r_w = g.track_radius_m, 0.5 * g.wheel_track_m, tyre.unloaded_radius_m
    w.static("/rig", rr.ViewCoordinates.RIGHT_HAND_Z_UP)
    w.static("/rig/track/paths", rr.LineStrips3D(
        [_circle(g.inner_path_radius_m), _circle(g.outer_path_radius_m)],
        colors=[(90, 90, 90), (90, 90, 90)], radii=[0.5 * tyre.width_m] * 2,
        labels=["inner (left) path", "outer (right) path"]))
    w.static("/rig/track/station0", rr.Arrows3D(origins=[[R - 2.0, 0, 0.01]], vectors=[[4.0, 0, 0]],
                                                colors=[(255, 255, 255)], labels=["station 0"]))
    w.static("/rig/shaft", rr.Cylinders3D(lengths=[g.arm_height_m + 1.0], radii=[0.4],
                                          centers=[[0, 0, 0.5 * (g.arm_height_m + 1.0)]],
                                          colors=[(160, 160, 170)], fill_mode="solid"))
    for i in range(1, g.n_trolleys + 1):
        arm = f"/rig/hub/arm{i}"
        w.static(arm, rr.Transform3D(rotation_axis_angle=rr.RotationAxisAngle(
            axis=[0, 0, 1], radians=(i - 1) * 2 * np.pi / g.n_trolleys)))
        w.static(f"{arm}/beam", rr.Boxes3D(centers=[[0.5 * R, 0, g.arm_height_m + 0.3]],
                                           half_sizes=[[0.5 * R, 0.15, 0.2]], colors=[(200, 200, 60)],
                                           fill_mode="solid"))
        tr = f"{arm}/trolley"
        w.static(tr, rr.Transform3D(translation=[R, 0, 0]))
        w.static(f"{tr}/body", rr.Boxes3D(centers=[[0, 0, fac.trolley.cg_height_m]],
                                          half_sizes=[[half_track - 0.1, 1.1, 0.45]],
                                          colors=[(40, 120, 200, 90)], fill_mode="solid",
                                          labels=[f"trolley {i}"]))
        # wheel frame: forward (CCW travel) is +y of the arm frame, left (inner) is -x
        w.static(f"{tr}/wheels", rr.Cylinders3D(
            lengths=[tyre.width_m] * 2, radii=[r_w] * 2,
            centers=[[-half_track, 0, r_w], [half_track, 0, r_w]],
            rotation_axis_angles=[rr.RotationAxisAngle(axis=[0, 1, 0], degrees=90.0)] * 2,
            colors=[(30, 30, 30)] * 2, fill_mode="solid"))
    shaft = _topic(measured, SHAFT_STATE)
    if shaft is None or len(shaft) == 0:
        return
    step_ns = int(1e9 / opts.rig_rate_hz)
    pick = np.flatnonzero(np.r_[True, np.diff((shaft.t_ns - shaft.t_ns[0]) // step_ns) > 0])
    t = shaft.t_ns[pick]
    theta = shaft.fields["angle_rad"][pick]
    q = np.zeros((len(t), 4))
    q[:, 2], q[:, 3] = np.sin(0.5 * theta), np.cos(0.5 * theta)      # xyzw about +z
    w.columns("/rig/hub", t, rr.Transform3D.columns(quaternion=q))
    _log_force_arrows(w, fac, t, measured, estimated, opts)


def _contact_source(measured: RunLog, estimated: RunLog | None, i: int, side: str):
    """The best contact-force topic for the 3D arrows: estimate, truth, then hub."""
    for top in (_topic(estimated, estimate_topic(i, side)),
                _topic(measured, truth_contact_topic(i, side)),
                _topic(measured, hub_topic(i, side))):
        if top is not None and len(top) and all(a in top.fields for a in AXES):
            return top
    return None


def _log_force_arrows(w: _Writer, fac: Facility, t: np.ndarray, measured: RunLog,
                      estimated: RunLog | None, opts: RecordingOptions) -> None:
    half = 0.5 * fac.geometry.wheel_track_m
    scale = opts.force_arrow_m_per_N
    for i in range(1, fac.geometry.n_trolleys + 1):
        vecs = []
        for side, x in zip(SIDES, (-half, half)):
            top = _contact_source(measured, estimated, i, side)
            if top is None:
                break
            fx, fy, fz = (np.interp(t, top.t_ns, np.nan_to_num(top.fields[a])) for a in ("fx_N", "fy_N", "fz_N"))
            # load of the tyre on the pavement (minus the road-on-tyre force), in the arm frame:
            # wheel x (forward) = arm +y, wheel y (left) = arm -x, z up
            vecs.append(np.column_stack([fy, -fx, -fz]) * scale)
        if len(vecs) != 2:
            continue
        vec = np.stack(vecs, axis=1)                                  # (n, 2, 3)
        contact = np.array([[-half, 0.0, 0.0], [half, 0.0, 0.0]])
        origins = contact[None, :, :] - vec                           # arrows end on the pavement
        entity = f"/rig/hub/arm{i}/trolley/loads"
        w.static(entity, rr.Arrows3D.from_fields(colors=[(220, 40, 40)] * 2, radii=0.05))
        w.columns(entity, t, rr.Arrows3D.columns(vectors=vec.reshape(-1, 3),
                                                 origins=origins.reshape(-1, 3)).partition([2] * len(t)))


# --- damage ----------------------------------------------------------------------------------

def _esal_colors(esal: np.ndarray, top: float) -> np.ndarray:
    """Station colours from dark blue (none) through yellow to red (the run's maximum)."""
    x = np.clip(esal / top, 0.0, 1.0) if top > 0 else np.zeros_like(esal)
    r = np.clip(2 * x, 0, 1)
    g = np.clip(2 - 2 * x, 0, 1) * np.clip(2 * x + 0.3, 0, 1)
    b = np.clip(1 - 3 * x, 0, 1) * 0.7
    return (np.stack([r, g, b], axis=-1) * 255).astype(np.uint8)


def _log_damage(w: _Writer, fac: Facility, d: DamageTimeline) -> None:
    g = fac.geometry
    n_st = g.n_stations
    angle = (np.arange(n_st) + 0.5) * 2 * np.pi / n_st
    ring = []
    for radius in (g.inner_path_radius_m, g.outer_path_radius_m):
        ring.append(np.column_stack([radius * np.cos(angle), radius * np.sin(angle), np.full(n_st, 0.02)]))
    positions = np.vstack(ring)
    top = float(max(np.max(d.esal_inner, initial=0.0), np.max(d.esal_outer, initial=0.0)))
    k = len(d.t_ns)
    colors = _esal_colors(np.hstack([d.esal_inner, d.esal_outer]), top)     # (K, 2 n_st, 3)
    w.static("/rig/track/esal", rr.Points3D.from_fields(radii=0.12))
    w.columns("/rig/track/esal", d.t_ns,
              rr.Points3D.columns(positions=np.tile(positions, (k, 1)),
                                  colors=colors.reshape(-1, 3)).partition([2 * n_st] * k))
    for label, esal in (("inner", d.esal_inner), ("outer", d.esal_outer)):
        entity = f"/damage/esal_{label}"
        for j in range(k):   # a bar chart is one tensor per row: K is small (snapshots)
            w.rec.set_time(TIMELINE, timestamp=np.datetime64(int(d.t_ns[j]), "ns"))
            w.rec.log(entity, rr.BarChart(esal[j], color=(200, 80, 40) if label == "outer" else (40, 80, 200)))
        w.rows[entity] = k
    if d.spectrum_kN is not None and d.spectrum_counts is not None:
        w.static("/damage/load_spectrum", rr.BarChart(np.asarray(d.spectrum_counts, dtype=float),
                                                      abscissa=np.asarray(d.spectrum_kN, dtype=float)))


# --- blueprint -------------------------------------------------------------------------------

def blueprint(fac: Facility, has_damage: bool = False) -> rrb.Blueprint:
    """Tabs: overview (3D and key loads), each trolley, the shaft, damage, data quality."""
    n = fac.geometry.n_trolleys
    load_range = (0.0, 1.6 * fac.trolley.static_load_N)
    eye = rrb.EyeControls3D(position=[1.4 * fac.geometry.track_radius_m, -1.6 * fac.geometry.track_radius_m,
                                      0.9 * fac.geometry.track_radius_m],
                            look_target=[0, 0, 0.5], eye_up=[0, 0, 1])
    overview = rrb.Horizontal(
        rrb.Spatial3DView(origin="/rig", name="Rig", eye_controls=eye),
        rrb.Vertical(
            rrb.TimeSeriesView(origin="/signals/trolley1", name="Trolley 1 wheel loads fz [N]",
                               contents=["$origin/left/fz_N", "$origin/right/fz_N"]),
            rrb.TimeSeriesView(origin="/signals/shaft", name="Shaft torque [N m]",
                               contents=["$origin/torque_Nm"]),
            rrb.TimeSeriesView(origin="/signals/shaft", name="Shaft speed [rad/s]",
                               contents=["$origin/speed_radps"]),
        ),
        column_shares=[3, 2], name="Overview")
    tabs = [overview]
    for i in range(1, n + 1):
        base = f"/signals/trolley{i}"
        views = []
        for axis, label in (("fz_N", "vertical fz [N]"), ("fy_N", "lateral fy [N]"), ("fx_N", "longitudinal fx [N]")):
            for side in SIDES:
                views.append(rrb.TimeSeriesView(
                    origin=f"{base}/{side}/{axis}", name=f"T{i} {side} {label}",
                    axis_y=rrb.ScalarAxis(range=load_range) if axis == "fz_N" else None,
                    plot_legend=rrb.PlotLegend(visible=True)))
        views.append(rrb.TimeSeriesView(origin=f"{base}/tie_rod/displacement_m", name=f"T{i} tie rod displacement [m]"))
        views.append(rrb.TimeSeriesView(origin=f"{base}/tie_rod/force_N", name=f"T{i} tie rod force [N]"))
        tabs.append(rrb.Grid(*views, grid_columns=2, name=f"Trolley {i}"))
    tabs.append(rrb.Grid(*[rrb.TimeSeriesView(origin=f"/signals/shaft/{f}", name=f"shaft {f}")
                           for f in ("speed_radps", "torque_Nm", "mx_Nm", "my_Nm")],
                         *[rrb.TimeSeriesView(origin=f"/signals/setpoint/{f}", name=f"setpoint {f}")
                           for f in ("speed_mps", "sideslip_rad", "load_N")],
                         grid_columns=2, name="Shaft"))
    if has_damage:
        tabs.append(rrb.Vertical(
            rrb.Horizontal(rrb.BarChartView(origin="/damage/esal_inner", name="ESAL per station, inner path"),
                           rrb.BarChartView(origin="/damage/esal_outer", name="ESAL per station, outer path")),
            rrb.Horizontal(rrb.BarChartView(origin="/damage/load_spectrum", name="axle load spectrum (kN)"),
                           rrb.Spatial3DView(origin="/rig", name="ESAL ring", contents=["/rig/track/**"])),
            name="Damage"))
    tabs.append(rrb.TextLogView(origin="/quality", name="Data quality"))
    return rrb.Blueprint(rrb.Tabs(*tabs), rrb.TimePanel(state="collapsed"),
                         rrb.SelectionPanel(state="collapsed"), rrb.BlueprintPanel(state="collapsed"))
