"""Measured and modelled runs side by side: the twin's signals matched by shaft angle."""

from __future__ import annotations

from typing import Iterable

import numpy as np

from aptlab.errors import InputError
from aptlab.runlog import SHAFT_STATE, RunLog, Topic


def align_by_angle(measured: RunLog, modelled: RunLog,
                   topics: Iterable[str] | None = None) -> tuple[np.ndarray, dict[str, dict[str, np.ndarray]]]:
    """The twin's signals on the measured shaft's time base, matched by shaft angle.

    A pavement feature is where it is on the track, not when: the twin's sample at the
    same unwrapped shaft angle is the one that corresponds. Where the rig stands still
    (the angle does not advance) time is used instead. Returns the measured shaft's
    time stamps [ns] and, per twin topic (those of ``topics``, default all), its fields on them.
    """
    m_shaft, t_shaft = measured.topics.get(SHAFT_STATE), modelled.topics.get(SHAFT_STATE)
    if m_shaft is None or t_shaft is None:
        raise InputError("matching a modelled run to a measured one needs /shaft/state in both")
    t = m_shaft.t_ns
    theta_m = m_shaft.fields["angle_rad"]
    theta_t = t_shaft.fields["angle_rad"]
    # the twin's time at which it reached each measured angle
    moving = np.r_[True, np.diff(theta_t) > 1e-9]
    tt = t_shaft.t_ns[moving].astype(float)
    at = theta_t[moving]
    t_equiv = np.interp(theta_m, at, tt)
    still = np.r_[False, np.diff(theta_m) <= 1e-9]
    t_equiv = np.where(still | (theta_m < at[0]) | (theta_m > at[-1]), t.astype(float) - t[0] + t_shaft.t_ns[0],
                       t_equiv)
    wanted = None if topics is None else set(topics)
    out = {}
    for name, top in modelled.topics.items():
        if len(top) < 2 or (wanted is not None and name not in wanted):
            continue
        out[name] = {k: np.interp(t_equiv, top.t_ns.astype(float), v) for k, v in top.fields.items()}
    return t, out


def on_time_base(t_ns: np.ndarray, top: Topic | None, field_: str) -> np.ndarray | None:
    """A measured field interpolated onto the time stamps ``t_ns`` [ns]; NaN where the
    sensor has a gap (over 2.5 of its sample periods) or outside its span. None when the
    topic or field is missing or holds under two samples."""
    if top is None or field_ not in top.fields or len(top) < 2:
        return None
    if top.t_ns is t_ns or (len(top) == len(t_ns) and np.array_equal(top.t_ns, t_ns)):
        return np.array(top.fields[field_], dtype=float)      # the same clock: no gap, no interpolation
    x = np.interp(t_ns, top.t_ns, top.fields[field_])
    period = np.median(np.diff(top.t_ns))
    idx = np.clip(np.searchsorted(top.t_ns, t_ns), 1, len(top) - 1)
    gap = (top.t_ns[idx] - top.t_ns[idx - 1]) > 2.5 * period
    outside = (t_ns < top.t_ns[0]) | (t_ns > top.t_ns[-1])
    x[gap | outside] = np.nan
    return x


def aligned_runlog(measured: RunLog, modelled: RunLog) -> RunLog:
    """The modelled run log on the measured shaft's time base, matched by shaft angle
    (:func:`align_by_angle`): after this, equal times are equal places on the track."""
    t, fields = align_by_angle(measured, modelled)
    out = RunLog(facility=modelled.facility, metadata=dict(modelled.metadata),
                 source=f"{modelled.source} (aligned by shaft angle)")
    for name, values in fields.items():
        out.add(Topic(name, t.copy(), values))
    return out
