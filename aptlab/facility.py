"""The facility configuration: TOML into frozen, validated dataclasses.

A facility file has one table per section below (``[geometry]``, ``[trolley]``, ...).
Every key is checked once, at load: unknown keys, missing keys, wrong types, NaN or
infinite numbers and values outside their physical range raise :class:`ConfigError`
naming the file, the key, the value and the expected range. Everything inside is SI.

``load_facility()`` with no path returns the reference facility (``data/facility.toml``,
shipped in the package, each value's provenance beside it).
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

from aptlab import config as cfg
from aptlab.errors import ConfigError
from aptlab.units import G_MPS2

FORMAT_VERSION = 1
"""Version of the facility file format (the top-level key ``format_version``)."""


_q = cfg.quantity                # a required number with its range and unit


def _qd(default: float, lo: float, hi: float, unit: str = "-", doc: str = "") -> Any:
    """A number with a default (keys added after format 1 was first written)."""
    return cfg.quantity(lo, hi, unit, doc, default=default)


_choice = cfg.choice


@dataclass(frozen=True)
class Geometry:
    """Track and rig geometry (facility frame F, docs/twin.md)."""

    track_radius_m: float = _q(0.5, 500.0, "m", "radius R of the trolley centre path (eq 3)")
    wheel_track_m: float = _q(0.2, 10.0, "m", "lateral distance between the two wheel centres")
    arm_height_m: float = _q(0.0, 10.0, "m", "height of the arm axis above the pavement")
    n_trolleys: int = _q(1, 16, "-", "trolleys, evenly spaced round the shaft")
    n_stations: int = _qd(360, 1, 100_000, "-", "equal angular bins, station 0 on +x")

    @property
    def inner_path_radius_m(self) -> float:
        """Radius of the left (inner) wheel path [m]: travel is counter-clockwise."""
        return self.track_radius_m - 0.5 * self.wheel_track_m

    @property
    def outer_path_radius_m(self) -> float:
        """Radius of the right (outer) wheel path [m]."""
        return self.track_radius_m + 0.5 * self.wheel_track_m


@dataclass(frozen=True)
class Trolley:
    """One loading trolley: single axle, two wheels, a chassis carrying steel blocks."""

    static_load_N: float = _q(1e3, 1e6, "N", "vertical load W_trolley on the axle (eq 4 W_TOT)")
    unsprung_mass_kg: float = _q(1.0, 5000.0, "kg", "unsprung mass per wheel")
    cg_height_m: float = _q(0.05, 5.0, "m", "sprung-mass centre of gravity above the pavement")
    roll_inertia_kgm2: float = _q(1.0, 1e7, "kg m^2", "sprung mass about its longitudinal axis")
    pitch_inertia_kgm2: float = _q(1.0, 1e7, "kg m^2", "sprung mass about its lateral axis")
    yaw_inertia_kgm2: float = _q(1.0, 1e7, "kg m^2", "sprung mass about its vertical axis")

    @property
    def mass_kg(self) -> float:
        """Total trolley mass m = W/g [kg] (eq 3)."""
        return self.static_load_N / G_MPS2

    @property
    def sprung_mass_kg(self) -> float:
        """Chassis and blocks: total mass less the two unsprung masses [kg]."""
        return self.mass_kg - 2.0 * self.unsprung_mass_kg


@dataclass(frozen=True)
class Tyre:
    """The tyres of one axle (two super singles) and their Fiala parameters."""

    unloaded_radius_m: float = _q(0.1, 2.0, "m")
    width_m: float = _q(0.05, 1.0, "m", "section width")
    radial_stiffness_N_per_m: float = _q(1e4, 1e8, "N/m", "per tyre")
    radial_damping_Ns_per_m: float = _q(0.0, 1e6, "N s/m", "per tyre")
    cornering_stiffness_axle_N_per_rad: float = _q(1e3, 1e8, "N/rad", "C_alpha of the axle (eq 2)")
    longitudinal_stiffness_axle_N: float = _q(1e3, 1e8, "N", "C_s of the axle per unit slip (eq 7)")
    mu_max: float = _q(0.05, 2.0, "-", "Fiala peak friction (zero slip)")
    mu_min: float = _q(0.05, 2.0, "-", "Fiala sliding friction (full slip)")
    rolling_resistance_f0: float = _q(0.0, 0.1, "-", "speed-independent coefficient (eq 4)")
    rolling_resistance_K_s2_per_m2: float = _q(0.0, 1e-3, "s^2/m^2", "speed-dependent coefficient (eq 4)")
    relaxation_length_m: float = _q(0.0, 5.0, "m", "lateral/longitudinal relaxation length")
    spin_inertia_kgm2: float = _qd(30.0, 0.01, 1e4, "kg m^2",
                                   "wheel and tyre about the axle (the twin's spinning body)")
    turn_slip: str = _choice(
        "none", ("none", "brush"),
        "none: Fiala as ADAMS/Chrono (slips at the wheel centre); brush: the brush model's "
        "turn slip (aptlab.tyre.FialaParams.turn_slip)")

    @property
    def cornering_stiffness_N_per_rad(self) -> float:
        """Cornering stiffness of one tyre [N/rad]: half the axle's."""
        return 0.5 * self.cornering_stiffness_axle_N_per_rad

    @property
    def longitudinal_stiffness_N(self) -> float:
        """Longitudinal slip stiffness of one tyre [N]: half the axle's."""
        return 0.5 * self.longitudinal_stiffness_axle_N


@dataclass(frozen=True)
class Suspension:
    """One trailing-arm suspension per wheel (paper Fig 3)."""

    spring_stiffness_N_per_m: float = _q(1e3, 1e8, "N/m", "at the wheel centre")
    damping_Ns_per_m: float = _q(0.0, 1e7, "N s/m", "at the wheel centre")
    trailing_arm_length_m: float = _q(0.05, 3.0, "m", "pivot to wheel centre")
    stiff_bar_stiffness_Nm_per_rad: float = _q(0.0, 1e10, "N m/rad",
                                               "torsion of the bar joining the arms (Fig 17)")
    trailing_arm_mass_kg: float = _qd(100.0, 0.0, 5000.0, "kg",
                                      "uniform arm, pivot to wheel centre; half of it is unsprung")
    knuckle_mass_kg: float = _qd(20.0, 0.0, 5000.0, "kg", "steering knuckle and hub (unsprung)")
    coupling: str = _choice("independent", ("independent", "stiff_bar"),
                            "independent trailing arms (Fig 16) or joined by a stiff bar (Fig 17)")


@dataclass(frozen=True)
class RailBearings:
    """Four vertical rails per trolley, two ball-recirculation bearings each (paper Fig 9)."""

    rails_per_trolley: int = _q(1, 16, "-")
    bearings_per_rail: int = _q(1, 8, "-")
    horizontal_stiffness_N_per_m: float = _q(1e3, 1e11, "N/m", "per bearing, K of Fig 12")
    damping_Ns_per_m: float = _q(0.0, 1e9, "N s/m", "per bearing")
    rail_spacing_longitudinal_m: float = _q(0.1, 10.0, "m")
    rail_spacing_lateral_m: float = _q(0.1, 10.0, "m")
    bearing_spacing_vertical_m: float = _q(0.01, 5.0, "m", "between the two bearings of a rail")
    bearing_centre_height_m: float = _qd(0.9, 0.0, 10.0, "m",
                                         "mid-height of each rail's bearing pair above the pavement")
    lateral_restraint: str = _choice(
        "couples", ("couples", "centre"),
        "couples: every bearing carries lateral force at its height (roll held by the "
        "couples, Fig 9); centre: lateral force at the pair's mid-height (roll free)")

    @property
    def bearings_per_trolley(self) -> int:
        return self.rails_per_trolley * self.bearings_per_rail


@dataclass(frozen=True)
class TieRod:
    """Steering knuckles joined by an actuated tie rod (paper Fig 13)."""

    steering_arm_m: float = _q(0.01, 2.0, "m", "knuckle arm length")
    stiffness_N_per_m: float = _q(1e3, 1e11, "N/m")
    actuator_range_m: float = _q(0.0, 0.5, "m", "+/- stroke of the actuated length")
    damping_Ns_per_m: float = _qd(2.5e4, 0.0, 1e9, "N s/m", "in series with the tie-rod stiffness")


@dataclass(frozen=True)
class Drive:
    """Motor, driveline and central shaft."""

    motor_power_W: float = _q(1e3, 1e8, "W", "P_motor (eq 9)")
    driveline_efficiency: float = _q(0.1, 1.0, "-", "eta_t (eq 9)")
    max_torque_Nm: float = _q(1e2, 1e8, "N m", "at the shaft, after the gearbox")
    shaft_inertia_kgm2: float = _q(1.0, 1e9, "kg m^2", "shaft and arms about the vertical axis")
    speed_kp_Nms_per_rad: float = _q(0.0, 1e10, "N m s/rad", "PI speed controller, proportional")
    speed_ki_Nm_per_rad: float = _q(0.0, 1e10, "N m/rad", "PI speed controller, integral")


@dataclass(frozen=True)
class Aerodynamics:
    """Aerodynamic drag of one trolley (eq 5)."""

    air_density_kg_per_m3: float = _q(0.5, 2.0, "kg/m^3", "rho")
    frontal_area_m2: float = _q(0.0, 50.0, "m^2", "S")
    drag_coefficient: float = _q(0.0, 3.0, "-", "C_x")


_SECTIONS: dict[str, type] = {
    "geometry": Geometry,
    "trolley": Trolley,
    "tyre": Tyre,
    "suspension": Suspension,
    "rail_bearings": RailBearings,
    "tie_rod": TieRod,
    "drive": Drive,
    "aerodynamics": Aerodynamics,
}


@dataclass(frozen=True)
class Facility:
    """A whole facility: identity plus one dataclass per section."""

    facility_id: str
    name: str
    geometry: Geometry
    trolley: Trolley
    tyre: Tyre
    suspension: Suspension
    rail_bearings: RailBearings
    tie_rod: TieRod
    drive: Drive
    aerodynamics: Aerodynamics
    source: str = field(default="<memory>", compare=False)

    @property
    def wheel_mass_kg(self) -> float:
        """Mass below a wheel-hub transducer [kg]: the wheel and tyre, the unsprung mass
        less half the trailing arm and the knuckle (the twin's wheel body)."""
        return self.trolley.unsprung_mass_kg - 0.5 * self.suspension.trailing_arm_mass_kg \
            - self.suspension.knuckle_mass_kg

    @property
    def total_load_N(self) -> float:
        """W: the static load of all trolleys together [N] (eqs 10-12)."""
        return self.geometry.n_trolleys * self.trolley.static_load_N

    def to_dict(self) -> dict[str, Any]:
        """The facility as the nested dict a TOML file holds."""
        out: dict[str, Any] = {"format_version": FORMAT_VERSION,
                               "facility_id": self.facility_id, "name": self.name}
        for section in _SECTIONS:
            out[section] = dataclasses.asdict(getattr(self, section))
        return out


def reference_facility_path() -> Path:
    """Path of the shipped reference facility file."""
    return Path(str(resources.files("aptlab") / "data" / "facility.toml"))


def load_facility(path: str | Path | None = None) -> Facility:
    """Read and validate a facility TOML file; ``None`` gives the reference facility."""
    path = reference_facility_path() if path is None else Path(path)
    return facility_from_dict(cfg.read_toml(path, "facility"), source=str(path))


def parse_facility(text: str, source: str = "<string>") -> Facility:
    """Validate facility TOML text; ``source`` names it in error messages."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML ({exc})") from None
    return facility_from_dict(data, source=source)


def facility_from_dict(data: Mapping[str, Any], source: str = "<dict>") -> Facility:
    """Validate a nested dict shaped like a facility file."""
    known = {"format_version", "facility_id", "name", *_SECTIONS}
    cfg.reject_unknown(data, known, source, "")
    cfg.require(data, known, source, "")
    version = data["format_version"]
    if version != FORMAT_VERSION:
        raise ConfigError(f"{source}: format_version = {version!r}; expected {FORMAT_VERSION}")
    ident = {k: _string(data[k], source, k) for k in ("facility_id", "name")}
    sections = {name: cfg.build(cls, data[name], source, name) for name, cls in _SECTIONS.items()}
    facility = Facility(**ident, **sections, source=source)
    _check_consistency(facility)
    return facility


def with_overrides(facility: Facility, overrides: Mapping[str, Any], source: str) -> Facility:
    """A copy of ``facility`` with some keys replaced (a scenario's ``[facility]`` table)."""
    data = facility.to_dict()
    for key, value in overrides.items():
        if isinstance(value, Mapping) and isinstance(data.get(key), dict):
            cfg.reject_unknown(value, set(data[key]), source, key)
            data[key] = {**data[key], **value}
        else:
            data[key] = value
    return facility_from_dict(data, source=source)


def facility_to_toml(facility: Facility) -> str:
    """TOML text that :func:`parse_facility` reads back to an equal facility."""
    return cfg.to_toml(facility.to_dict())


def _string(value: Any, source: str, key: str) -> str:
    if not isinstance(value, str) or not value.strip():
        raise ConfigError(f"{source}: {key} = {value!r}; expected a non-empty string")
    return value


def _check_consistency(fac: Facility) -> None:
    """Cross-field checks that no single range can express."""
    src = fac.source
    if fac.tyre.mu_min > fac.tyre.mu_max:
        raise ConfigError(f"{src}: [tyre] mu_min = {fac.tyre.mu_min} exceeds mu_max = "
                          f"{fac.tyre.mu_max}; expected mu_min <= mu_max")
    if fac.geometry.inner_path_radius_m <= fac.tyre.width_m:
        raise ConfigError(f"{src}: [geometry] wheel_track_m = {fac.geometry.wheel_track_m} leaves "
                          f"no inner path on track_radius_m = {fac.geometry.track_radius_m}; "
                          f"expected wheel_track_m < 2 * track_radius_m")
    if fac.trolley.sprung_mass_kg <= 0.0:
        raise ConfigError(f"{src}: [trolley] unsprung_mass_kg = {fac.trolley.unsprung_mass_kg} "
                          f"leaves no sprung mass of static_load_N / g = {fac.trolley.mass_kg:.0f} kg")
