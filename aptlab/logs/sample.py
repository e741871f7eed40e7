"""A small, plausible run of the reference facility, for tests and ``make demo``.

Not a simulation (that is the twin's job): closed-form signals with the right sizes so
that every topic of the log format is present with believable values. The rig starts at
standstill, ramps to 10 km/h at the track radius and runs the paper's rough-road case:
a 2.5 m, 50 mm sinusoid under the left (inner) wheels, the right track flat; sideslip
steps to 1 degree. Hub transducers on trolleys 1 and 3 only (they are expensive).

``python -m aptlab.logs.sample data/sample_run.mcap`` writes ``data/sample_run.mcap``.
"""

from __future__ import annotations

import math
import sys

import numpy as np

from aptlab.facility import Facility, load_facility, facility_to_toml
from aptlab.runlog import (FACILITY_ATTACHMENT, SETPOINT, SHAFT_STATE, SIDES, RunLog, Topic,
                           hub_topic, new_metadata, suspension_topic, tie_rod_topic,
                           truth_contact_topic)
from aptlab.units import DEG, G_MPS2, KMH, NS_PER_S

SAMPLE_START_NS = 1_796_947_200_000_000_000
"""2026-12-11T00:00:00Z [ns]."""

HUB_TROLLEYS = (1, 3)


def sample_runlog(duration_s: float = 5.0, rate_hz: float = 1000.0, seed: int = 7,
                  facility: Facility | None = None, speed_kmh: float = 10.0) -> RunLog:
    """A run log with every log-format topic (see the module docstring).

    Parameters
    ----------
    duration_s : float
        Length of the run [s].
    rate_hz : float
        Sample rate of the sensor topics [Hz].
    seed : int
        Seed of the measurement noise.
    facility : Facility, optional
        Default: the reference facility.
    speed_kmh : float
        Cruise speed at the track radius [km/h] (an edge value, converted once).
    """
    fac = facility or load_facility()
    rng = np.random.default_rng(seed)
    n = int(round(duration_s * rate_hz))
    period_ns = int(round(NS_PER_S / rate_hz))
    t_ns = SAMPLE_START_NS + np.arange(n, dtype=np.int64) * period_ns
    t = np.arange(n) / rate_hz
    R = fac.geometry.track_radius_m
    v_set = speed_kmh * KMH                       # [m/s] at R
    t_still, t_ramp = 0.5, 1.5                    # standstill, then ramp [s]
    ramp = np.clip((t - t_still) / t_ramp, 0.0, 1.0)
    v = v_set * ramp * ramp * (3 - 2 * ramp)      # smooth-step speed at R [m/s]
    omega = v / R                                 # shaft speed [rad/s]
    theta = np.concatenate(([0.0], np.cumsum(0.5 * (omega[1:] + omega[:-1]) / rate_hz)))
    alpha = np.where(t >= 2.0, 1.0 * DEG, 0.0)    # sideslip set point [rad]
    alpha = alpha * np.clip((t - 2.0) / 0.3, 0.0, 1.0)
    w = fac.trolley.static_load_N
    c_alpha_tyre = fac.tyre.cornering_stiffness_N_per_rad
    f_rr = fac.tyre.rolling_resistance_f0 + fac.tyre.rolling_resistance_K_s2_per_m2 * v ** 2
    m = w / G_MPS2
    topics: dict[str, Topic] = {}

    def noise(scale: float) -> np.ndarray:
        return rng.normal(0.0, scale, n)

    fz_sum = np.zeros(n)
    for i in range(1, 5):
        phase0 = (i - 1) * math.pi / 2
        rod_force = np.zeros(n)
        for side in SIDES:
            r_path = fac.geometry.inner_path_radius_m if side == "left" else fac.geometry.outer_path_radius_m
            s = (theta + phase0) * r_path                       # distance along the path [m]
            if side == "left":
                z = 0.05 * np.sin(2 * math.pi * s / 2.5)        # road profile [m]
                zdd = -0.05 * (2 * math.pi / 2.5) ** 2 * (v * r_path / R) ** 2 * np.sin(2 * math.pi * s / 2.5)
            else:
                z = np.zeros(n)
                zdd = np.zeros(n)
            # dynamic load: the road through the tyre, smoothed by the suspension
            dyn = 0.6 * fac.tyre.radial_stiffness_N_per_m * 0.1 * z * ramp
            lateral_transfer = m * v ** 2 / R * fac.trolley.cg_height_m / fac.geometry.wheel_track_m
            fz_contact = 0.5 * w + dyn + (lateral_transfer if side == "right" else -lateral_transfer)
            fy_contact = c_alpha_tyre * alpha + 0.5 * m * v ** 2 / R
            fx_contact = -f_rr * fz_contact * (v > 0.01)
            mz_contact = -0.08 * fy_contact                     # pneumatic trail 8 cm [N m]
            fz_sum += fz_contact
            rod_force += mz_contact / fac.tie_rod.steering_arm_m * (1 if side == "left" else -1)
            topics[truth_contact_topic(i, side)] = Topic(
                truth_contact_topic(i, side), t_ns,
                {"fx_N": fx_contact, "fy_N": fy_contact, "fz_N": fz_contact, "mz_Nm": mz_contact})
            stroke = 0.3 * z * ramp - (fz_contact - 0.5 * w) / fac.suspension.spring_stiffness_N_per_m
            topics[suspension_topic(i, side)] = Topic(
                suspension_topic(i, side), t_ns, {"stroke_m": np.round(stroke + noise(2e-5), 6)})
            if i in HUB_TROLLEYS:
                rw = fac.tyre.unloaded_radius_m
                # the hub weighs everything above the wheel: the contact force less the
                # wheel's weight, vertical inertia and centripetal force (aptlab.hubload)
                m_w = fac.wheel_mass_kg
                hub = {
                    "fx_N": fx_contact + noise(40.0),
                    "fy_N": fy_contact - m_w * (v / R) ** 2 * r_path + noise(60.0),
                    "fz_N": fz_contact - m_w * (G_MPS2 + zdd * 0.5) + noise(120.0),
                    "mx_Nm": -fy_contact * rw + noise(30.0),
                    "my_Nm": fx_contact * rw + noise(20.0),
                    "mz_Nm": mz_contact + noise(15.0),
                    "az_mps2": zdd * 0.5 + noise(0.3),
                }
                topics[hub_topic(i, side)] = Topic(hub_topic(i, side), t_ns,
                                                   {k: np.round(x, 1) for k, x in hub.items()})
        topics[tie_rod_topic(i)] = Topic(tie_rod_topic(i), t_ns, {
            "displacement_m": np.round(alpha * fac.tie_rod.steering_arm_m + noise(2e-5), 6),
            "force_N": np.round(rod_force + noise(50.0), 1)})
    torque = (f_rr * fz_sum + 4 * c_alpha_tyre * alpha ** 2 * 2) * R * (v > 0.01)
    if n > 1:  # rig inertia: shaft plus four trolleys at R
        torque += (fac.drive.shaft_inertia_kgm2 + 4 * m * R ** 2) * np.gradient(omega, t)
    shaft = {"angle_rad": theta, "speed_radps": omega + noise(2e-4),
             "torque_Nm": np.round(torque + noise(300.0), 0),
             "mx_Nm": np.round(2e3 * np.sin(4 * theta) * ramp + noise(150.0), 0),
             "my_Nm": np.round(2e3 * np.cos(4 * theta) * ramp + noise(150.0), 0)}
    topics[SHAFT_STATE] = Topic(SHAFT_STATE, t_ns, shaft)
    # set points: sent when they change
    sp_t = np.array([0.0, t_still, 2.0]) if duration_s > 2.0 else np.array([0.0])
    sp_t = sp_t[sp_t < duration_s]
    topics[SETPOINT] = Topic(SETPOINT, SAMPLE_START_NS + (sp_t * NS_PER_S).astype(np.int64), {
        "speed_mps": np.where(sp_t >= t_still, v_set, 0.0),
        "sideslip_rad": np.where(sp_t >= 2.0, 1.0 * DEG, 0.0),
        "load_N": np.full(sp_t.size, w)})
    md = new_metadata("sample-0001", fac.facility_id, SAMPLE_START_NS, scenario="rough_road_10kmh",
                      operator="aptlab.logs.sample")
    return RunLog(topics=topics, metadata=md,
                  attachments={FACILITY_ATTACHMENT: facility_to_toml(fac).encode()},
                  facility=fac, source="aptlab.logs.sample")


SAMPLE_CHUNK_BYTES = 256 << 10
"""Chunk size of the sample file [bytes]: smaller than the default so that salvage
demos on it (cut it, flip a byte) lose one chunk of several."""


def write_sample(path, **kwargs) -> None:
    """Write :func:`sample_runlog` to ``path``: protobuf blocks, zstd, 256 KiB chunks."""
    from aptlab.logs import write_run

    write_run(path, sample_runlog(**kwargs), chunk_size=SAMPLE_CHUNK_BYTES)


if __name__ == "__main__":  # pragma: no cover
    write_sample(sys.argv[1] if len(sys.argv) > 1 else "data/sample_run.mcap")
