"""The data-quality report of a run log: what fusion and damage must not trust.

Per topic (the time axis): sample rate and jitter, gaps and dropouts, duplicate and
out-of-order timestamps, time lost to file damage. Per field: NaN and inf, clipping at
the sensor's range, stuck (constant) stretches, spikes, offset at standstill.

Every problem is a :class:`Finding` with a severity and a time range ``[start_ns,
end_ns)`` [ns]; :meth:`QualityReport.bad_intervals` and :meth:`QualityReport.good_mask`
turn them into what a stage needs to exclude data. The report is plain data and
round-trips through JSON (:meth:`QualityReport.to_json` / :meth:`QualityReport.from_json`).
The report's data classes live beside the run log that carries them (:mod:`aptlab.runlog`);
this module holds the checks.

Pure numpy; no mcap import.
"""

from __future__ import annotations

from typing import Mapping

import numpy as np

from aptlab.runlog import (SETPOINT, SHAFT_STATE, Finding, QualityReport, RunLog, Topic, TopicStats,
                           topic_kind)
from aptlab.units import G_MPS2

MAX_FINDINGS_PER_KIND = 50
"""Findings listed per (topic, field, kind); the rest are summed into one more finding."""

GAP_FACTOR = 2.5
"""A time step longer than this many nominal periods is a gap [-]."""

SPIKE_SIGMAS = 12.0
"""A sample deviating from both neighbours by more than this many robust standard
deviations of the first difference is a spike [-]."""

SPIKE_BLOCK = 1000
"""Samples per block of the local spread spikes are also judged against [-] (1 s at 1 kHz)."""

STUCK_MIN_SAMPLES = 50
STUCK_MIN_NS = 500_000_000
"""An identical value repeated for at least this many samples and this long [ns] is stuck."""

CLIP_MIN_RUN = 3
"""Consecutive samples at the signal's extreme that count as clipping [-]."""

STANDSTILL_SPEED_RADPS = 0.002
"""Shaft speed below which the rig is at standstill [rad/s]."""

STANDSTILL_MIN_NS = 250_000_000
"""Shortest standstill used for the offset check, after the margins [ns]."""

STANDSTILL_MARGIN_NS = 100_000_000
"""Time cut from both ends of a standstill before averaging (start of motion) [ns]."""

ZERO_AT_REST = ("speed_radps", "torque_Nm", "fx_N", "fy_N", "mz_Nm")
"""Fields that read zero at standstill; their mean there is their offset."""

OFFSET_LIMITS = {"speed_radps": 0.005, "torque_Nm": 200.0, "fx_N": 500.0, "fy_N": 500.0,
                 "mz_Nm": 100.0}
"""Offsets at standstill above these [field units] are warnings."""

FZ_STATIC_TOLERANCE = 0.05
"""Relative deviation of a hub fz at standstill from half the trolley's static load
less the wheel's weight below the hub (from the facility config), or of a contact fz
from half the load, that is a warning [-]."""


# --- helpers ---------------------------------------------------------------------------

MEDIAN_SAMPLES = 200_000
"""Medians (nominal period, robust spread) are taken over at most this many evenly
strided values: exact for short signals, a statistically equivalent estimate for long
ones at a fraction of the cost."""


def _block_sigma(d: np.ndarray) -> np.ndarray:
    """Robust standard deviation of the differences ``d`` per block of
    :data:`SPIKE_BLOCK` (from every tenth value), one per difference: a transient that
    moves every difference of its block (a start, a setpoint change) is judged against
    its own spread, not against the noise of a quiet run (on a noise-free simulated
    start every smooth extremum was a spike)."""
    B = SPIKE_BLOCK
    nb = max(1, d.size // B)
    blocks = d[:nb * B].reshape(nb, B)[:, ::10] if d.size >= B else d[None, ::10]
    med = np.median(blocks, axis=1, keepdims=True)
    sig = 1.4826 * np.median(np.abs(blocks - med), axis=1)
    out = np.repeat(sig, B)[:d.size]
    return np.concatenate([out, np.full(d.size - out.size, sig[-1])])


def _median(a: np.ndarray) -> float:
    if a.size > MEDIAN_SAMPLES:
        a = a[:: a.size // MEDIAN_SAMPLES]
    return float(np.median(a))


def _runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and stop (exclusive) indices of the True runs of ``mask``."""
    if mask.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    d = np.diff(np.concatenate(([0], mask.view(np.int8), [0])))
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def _end_of(t: np.ndarray, stop: int, period: float | None) -> int:
    """Exclusive end time [ns] of a run ending at sample ``stop - 1``."""
    if stop < t.size:
        return int(t[stop])
    return int(t[stop - 1]) + int(period or 1)


class _Collector:
    def __init__(self) -> None:
        self.findings: list[Finding] = []

    def ranges(self, topic: str, field_: str | None, kind: str, severity: str, t: np.ndarray,
               starts: np.ndarray, stops: np.ndarray, period: float | None, what: str,
               value: float | None = None) -> None:
        n = len(starts)
        if n == 0:
            return
        for s, e in zip(starts[:MAX_FINDINGS_PER_KIND], stops[:MAX_FINDINGS_PER_KIND]):
            s, e = int(s), int(e)
            self.findings.append(Finding(topic, field_, kind, severity, int(t[s]),
                                         _end_of(t, e, period), e - s, value,
                                         f"{topic}{'.' + field_ if field_ else ''}: {what}, "
                                         f"{e - s} samples"))
        if n > MAX_FINDINGS_PER_KIND:
            rest_s, rest_e = starts[MAX_FINDINGS_PER_KIND:], stops[MAX_FINDINGS_PER_KIND:]
            cnt = int((rest_e - rest_s).sum())
            self.findings.append(Finding(topic, field_, kind, severity, int(t[rest_s[0]]),
                                         _end_of(t, int(rest_e[-1]), period), cnt, value,
                                         f"{topic}{'.' + field_ if field_ else ''}: {n - MAX_FINDINGS_PER_KIND} "
                                         f"more {kind} ranges ({cnt} samples), range spans them all"))


def _time_axis(c: _Collector, top: Topic, event_like: bool, out_of_order: int) -> TopicStats:
    t = top.t_ns
    n = t.size
    stats = TopicStats(n, int(t[0]) if n else None, int(t[-1]) if n else None, None, None, None)
    if n < 2:
        return stats
    dt = np.diff(t)
    dup = dt == 0
    if dup.any():
        starts, stops = _runs(dup)
        c.ranges(top.name, None, "duplicate_time", "warning", t, starts, stops + 1, None,
                 "duplicate timestamps")
    if out_of_order:
        c.findings.append(Finding(top.name, None, "out_of_order", "warning", stats.start_ns,
                                  int(t[-1]) + 1, out_of_order, None,
                                  f"{top.name}: {out_of_order} timestamps out of order in the file "
                                  "(samples were sorted)"))
    pos = dt[dt > 0]
    if pos.size == 0:
        return stats
    period = _median(pos)
    stats.period_ns = period
    stats.rate_hz = 1e9 / period
    normal = pos[(pos > 0.5 * period) & (pos < 1.5 * period)]
    stats.jitter_ns = float(normal.std()) if normal.size else None
    if event_like:
        return stats
    gap = dt > GAP_FACTOR * period
    if gap.any():
        idx = np.flatnonzero(gap)
        stats.gaps = int(idx.size)
        stats.gap_time_ns = int((dt[idx] - period).sum())
        for k, i in enumerate(idx[:MAX_FINDINGS_PER_KIND]):
            missing = int(round(dt[i] / period)) - 1
            c.findings.append(Finding(top.name, None, "gap", "warning", int(t[i]) + 1, int(t[i + 1]),
                                      missing, float(dt[i]) * 1e-9,
                                      f"{top.name}: gap of {dt[i] * 1e-9:.4g} s "
                                      f"(about {missing} samples missing)"))
        if idx.size > MAX_FINDINGS_PER_KIND:
            rest = idx[MAX_FINDINGS_PER_KIND:]
            c.findings.append(Finding(top.name, None, "gap", "warning", int(t[rest[0]]) + 1,
                                      int(t[rest[-1] + 1]), int(rest.size), None,
                                      f"{top.name}: {rest.size} more gaps"))
    return stats


def _field_checks(c: _Collector, top: Topic, name: str, x: np.ndarray, period: float | None,
                  event_like: bool, ranges: Mapping[str, tuple[float, float]],
                  truth: bool = False) -> None:
    t = top.t_ns
    finite = np.isfinite(x)
    all_finite = bool(finite.all())
    if not all_finite:
        for kind, mask in (("nan", np.isnan(x)), ("inf", np.isinf(x))):
            if mask.any():
                s, e = _runs(mask)
                c.ranges(top.name, name, kind, "error", t, s, e, period, f"{kind.upper()} values")
    xf = x if all_finite else x[finite]
    if xf.size < 3 or event_like or truth:
        return  # set points are events; simulator truth is noise-free by design
    lo_hi = ranges.get(f"{top.name}.{name}") or ranges.get(name)
    lo, hi = float(xf.min()), float(xf.max())
    if lo == hi:
        c.findings.append(Finding(top.name, name, "constant", "error", int(t[0]), _end_of(t, t.size, period),
                                  int(x.size), lo, f"{top.name}.{name}: constant {lo:g} over the whole run"))
        return
    # clipping: at a known sensor range, or runs sitting exactly at the extreme
    moving = None
    if name == "angle_rad" and "speed_radps" in top.fields:
        moving = np.abs(top.fields["speed_radps"]) > STANDSTILL_SPEED_RADPS
    for bound, at in ((hi, x >= (lo_hi[1] if lo_hi else hi)), (lo, x <= (lo_hi[0] if lo_hi else lo))):
        if moving is not None:
            at &= moving
        if not lo_hi and np.count_nonzero(at) < CLIP_MIN_RUN:
            continue  # cannot hold a run of CLIP_MIN_RUN
        s, e = _runs(at)
        keep = (e - s) >= (1 if lo_hi else CLIP_MIN_RUN)
        c.ranges(top.name, name, "clipping", "error", t, s[keep], e[keep], period,
                 f"clipped at {bound:g}", bound)
    # stuck: the same value repeated for long
    same = np.concatenate(([False], x[1:] == x[:-1]))
    s, e = _runs(same)
    if s.size:
        s = s - 1  # the run starts at the first of the equal samples
        long = (e - s) >= STUCK_MIN_SAMPLES
        if long.any():
            span = t[np.minimum(e[long], t.size - 1)] - t[s[long]]
            sel = np.flatnonzero(long)[span >= STUCK_MIN_NS]
            if name == "angle_rad" and "speed_radps" in top.fields:
                # the shaft angle legitimately stands still when the shaft does
                speed = np.abs(top.fields["speed_radps"])
                sel = np.array([k for k in sel if np.nanmean(speed[s[k]:e[k]]) > STANDSTILL_SPEED_RADPS],
                               dtype=np.int64)
            c.ranges(top.name, name, "stuck", "error", t, s[sel], e[sel], period, "stuck value")
    # spikes: a sample far from both neighbours, opposite jumps
    if xf.size >= 5 and all_finite:
        d = np.diff(x)
        med = _median(d)
        mad = _median(np.abs(d - med))
        sigma = 1.4826 * mad
        if sigma > 0:
            thr = SPIKE_SIGMAS * np.maximum(sigma, _block_sigma(d))[1:]
            spike = (np.abs(d[:-1]) > thr) & (np.abs(d[1:]) > thr) & (np.sign(d[:-1]) != np.sign(d[1:]))
            idx = np.flatnonzero(spike) + 1
            c.ranges(top.name, name, "spike", "warning", t, idx, idx + 1, period, "spike")


def _standstill(c: _Collector, log: RunLog) -> None:
    shaft = log.topics.get(SHAFT_STATE)
    if shaft is None or "speed_radps" not in shaft.fields or len(shaft) < 2:
        return
    still = np.abs(shaft.fields["speed_radps"]) < STANDSTILL_SPEED_RADPS
    s, e = _runs(still)
    spans = [(int(shaft.t_ns[a]) + STANDSTILL_MARGIN_NS, int(shaft.t_ns[b - 1]) - STANDSTILL_MARGIN_NS)
             for a, b in zip(s, e)
             if shaft.t_ns[b - 1] - shaft.t_ns[a] >= STANDSTILL_MIN_NS + 2 * STANDSTILL_MARGIN_NS]
    if not spans:
        return
    half_load = None
    if log.facility is not None:
        half_load = 0.5 * log.facility.trolley.static_load_N
        below_hub_N = log.facility.wheel_mass_kg * G_MPS2   # a hub does not weigh the wheel below it
    for top in log.topics.values():
        kind = topic_kind(top.name)
        if kind in (None, "setpoint"):
            continue
        for name, x in top.fields.items():
            check_fz = name == "fz_N" and kind in ("hub", "contact") and half_load is not None
            if name not in ZERO_AT_REST and not check_fz:
                continue
            for a, b in spans:
                m = (top.t_ns >= a) & (top.t_ns <= b) & np.isfinite(x)
                if m.sum() < 10:
                    continue
                mean = float(x[m].mean())
                if check_fz:
                    expected = half_load - below_hub_N if kind == "hub" else half_load
                    dev = mean - expected
                    bad = abs(dev) > FZ_STATIC_TOLERANCE * half_load
                    text = (f"{top.name}.fz_N at standstill {mean:.6g} N, {dev:+.4g} N from half "
                            f"the trolley's static load" + (" less the wheel below the hub" if kind == "hub" else ""))
                    value = dev
                else:
                    bad = abs(mean) > OFFSET_LIMITS[name]
                    text = f"{top.name}.{name} offset at standstill {mean:.4g}"
                    value = mean
                c.findings.append(Finding(top.name, name, "standstill_offset",
                                          "warning" if bad else "info", a, b + 1, int(m.sum()),
                                          value, text))


def quality_report(log: RunLog, ranges: Mapping[str, tuple[float, float]] | None = None,
                   out_of_order: Mapping[str, int] | None = None) -> QualityReport:
    """Compute the data-quality report of ``log``.

    Parameters
    ----------
    log : RunLog
        A run log (as read, or modelled); its ``salvage`` report adds the "lost" findings.
    ranges : mapping, optional
        Sensor ranges ``{"fz_N" or "/topic.fz_N": (lo, hi)}`` [field units]; samples at or
        beyond them are clipped. Without a range, clipping is a run of at least
        :data:`CLIP_MIN_RUN` samples exactly at the signal's extreme.
    out_of_order : mapping, optional
        Timestamps found out of order per topic at ingest (the reader sorts them).

    Returns
    -------
    QualityReport
    """
    ranges = ranges or {}
    if out_of_order is None:
        out_of_order = getattr(log, "_out_of_order", {}) or {}
    c = _Collector()
    rep = QualityReport(source=log.source)
    for name, top in log.topics.items():
        event_like = name == SETPOINT
        stats = _time_axis(c, top, event_like, int(out_of_order.get(name, 0)))
        rep.topics[name] = stats
        for fname, x in top.fields.items():
            _field_checks(c, top, fname, x, stats.period_ns, event_like, ranges,
                          truth=topic_kind(name) == "contact")
        kind = topic_kind(name)
        if kind is not None:
            from aptlab.runlog import KIND_FIELDS

            missing = [f for f in KIND_FIELDS[kind] if f not in top.fields]
            if missing:
                c.findings.append(Finding(name, None, "missing_field", "warning", stats.start_ns,
                                          None if stats.end_ns is None else stats.end_ns + 1,
                                          0, None, f"{name}: fields {', '.join(missing)} absent"))
    _standstill(c, log)
    if log.salvage is not None:
        for r in log.salvage.lost:
            topics = [r.topic] if r.topic is not None else list(log.topics)
            for tname in topics:
                c.findings.append(Finding(tname, None, "lost", "error", r.start_ns, r.end_ns, 0,
                                          None, f"{tname}: data lost ({r.reason})"))
                if tname in rep.topics and r.start_ns is not None and r.end_ns is not None:
                    rep.topics[tname].lost_ns += max(0, r.end_ns - r.start_ns)
    rep.findings = c.findings
    return rep
