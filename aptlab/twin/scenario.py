"""Scenarios for ``aptlab simulate``: a TOML file describing one simulated test run.

::

    format_version = 1
    name = "rough-road"
    description = "..."
    duration_s = 60.0             # default; --duration overrides
    seed = 1                      # default; --seed overrides (ISO 8608 roads, sensor noise)
    start_time_ns = 1767225600000000000   # optional, UTC epoch [ns] of the first sample
    start_angle_deg = 0.0         # optional, shaft angle at the first sample (from station 0)
                                  # a run that begins at speed had been running: 8 s before
                                  # its first sample are simulated and dropped
    dt_s = 0.001                  # optional twin step [s]
    reuse = true                  # optional: a constant schedule uses steady reuse

    [facility]                    # overrides of the reference facility: the MODEL
    suspension = { coupling = "independent" }

    [schedule]                    # knots, piecewise linear; scalars for one operating point
    t_s = [0.0, 10.0]
    speed_kmh = [10.0, 10.0]
    sideslip_deg = [0.0, 0.0]

    [profiles.inner]              # aptlab.road.profile_from_config tables
    kind = "sinusoid"
    wavelength_m = 2.5
    amplitude_m = 0.05
    [profiles.outer]
    kind = "flat"

    [sensors]                     # aptlab.twin.sensors

    [real]                        # how the simulated ("real") rig differs from the model
    facility = { tyre = { radial_stiffness_N_per_m = 1.1e6 } }
    [[real.trolley]]
    trolley = 2
    damper_scale = 0.6            # a worn damper
    rail_misalignment_m = 1e-4    # a preloaded bearing
    [real.profiles.inner]         # the pavement as built: added to the designed profile
    kind = "iso8608"
    class = "A"

The log's ``facility.toml`` attachment is the model facility; the twin runs the real
one, so measured and modelled loads differ as they do in life. Likewise the log's
``scenario.toml`` attachment holds the designed road (``[profiles]``), which is all the
twin of the run can rebuild, while the simulated rig drives over the designed road plus
``[real.profiles]``: the construction roughness a real pavement has on top of its
design, which no model of the run knows (:meth:`Scenario.real_profiles`). An iso8608
table there without its own ``seed`` draws its phases from a seed derived from the
run's (:func:`real_profile_seed`), never the designed road's phases.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from aptlab import road
from aptlab import runlog as rl
from aptlab.errors import ConfigError, InputError
from aptlab.facility import Facility, load_facility, with_overrides
from aptlab.twin.sensors import SensorConfig
from aptlab.twin.sim import Schedule, TrolleyVariation
from aptlab.units import DEG, KMH

FORMAT_VERSION = 1
_TOP = {"format_version", "name", "description", "duration_s", "seed", "start_time_ns", "dt_s",
        "reuse", "start_angle_deg", "facility", "schedule", "profiles", "sensors", "real"}
_PATHS = {"inner": "left", "outer": "right"}


@dataclass(frozen=True)
class Scenario:
    """A parsed scenario (module doc). Speeds and angles are SI inside."""

    name: str
    description: str
    duration_s: float
    seed: int
    start_time_ns: int
    dt_s: float
    reuse: bool
    facility: Facility               # the model: attached to the log
    real_facility: Facility          # what the twin simulates
    variations: tuple[TrolleyVariation, ...]
    schedule: Schedule
    profile_tables: dict[str, dict[str, Any]]
    sensors: SensorConfig
    source: str
    base_dir: Path
    real_profile_tables: dict[str, dict[str, Any]] = field(default_factory=dict)   # [real.profiles]
    start_angle_rad: float = 0.0     # shaft angle at the first sample

    def profiles(self, seed: int) -> dict[str, road.Profile]:
        """The designed wheel-path profiles by side (left = inner), built with ``seed``:
        the road the log's scenario attachment names and the twin of the run rebuilds."""
        return self._build(self.profile_tables, seed, "profiles")

    def real_profiles(self, seed: int) -> dict[str, road.Profile]:
        """The profiles the simulated rig drives over: the designed ones plus
        ``[real.profiles]`` (module doc), as one sampled profile per side."""
        designed = self.profiles(seed)
        extra = self._build(self.real_profile_tables, real_profile_seed(seed), "real.profiles")
        return {side: superpose(designed[side], extra[side]) for side in designed}

    def _build(self, tables: Mapping[str, Mapping[str, Any]], seed: int,
               where: str) -> dict[str, road.Profile]:
        g = self.real_facility.geometry
        radius = {"left": g.inner_path_radius_m, "right": g.outer_path_radius_m}
        out = {}
        for path, side in _PATHS.items():
            table = tables.get(path, {"kind": "flat"})
            out[side] = road.profile_from_config(table, 2.0 * math.pi * radius[side], seed,
                                                 base_dir=self.base_dir,
                                                 source=f"{self.source} [{where}.{path}]")
        return out

    @property
    def is_steady(self) -> bool:
        """One operating point held throughout, at a positive speed."""
        s = self.schedule
        return (len(set(s.speed_mps)) == 1 and len(set(s.sideslip_rad)) == 1
                and s.speed_mps[0] > 0.0)


def real_profile_seed(seed: int) -> int:
    """The seed of the ``[real.profiles]`` roads of a run of seed ``seed``: another
    stream than the designed road's (an ISO 8608 overlay drawn with the designed road's
    own seed would be a scaled copy of it, not construction roughness)."""
    return int(np.random.SeedSequence([int(seed), 0x7EA1]).generate_state(1)[0])


def superpose(base: road.Profile, extra: road.Profile) -> road.Profile:
    """``base`` + ``extra``: ``base`` itself if ``extra`` is flat, else a periodic
    sampled profile on the union of their nodes (a sinusoid or flat profile has none:
    the other's nodes), heights and slopes summed exactly at the nodes.

    Both must be periodic over the same lap (every scenario road is).
    """
    if isinstance(extra, road.FlatProfile):
        return base
    if base.period_m is None or extra.period_m is None or abs(base.period_m - extra.period_m) > 1e-9:
        raise ConfigError(f"[real.profiles]: {extra.description} and {base.description} must "
                          f"be periodic over the same lap")
    nodes = [p.s_m for p in (base, extra) if isinstance(p, road.SampledProfile)]
    if not nodes:                  # two analytic profiles: a 1 cm grid
        nodes = [np.arange(math.ceil(base.period_m / 0.01)) * (base.period_m / math.ceil(base.period_m / 0.01))]
    s = np.unique(np.concatenate(nodes))
    return road.SampledProfile(base.period_m, f"{base.description} + {extra.description} (as built)",
                               s, base.height_m(s) + extra.height_m(s), base.slope(s) + extra.slope(s))


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file (:class:`ConfigError` naming file and key)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such scenario file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
    return scenario_from_dict(data, source=str(path), base_dir=path.parent)


def _num(data: Mapping[str, Any], key: str, src: str, default: Any = None, lo: float = -math.inf,
         hi: float = math.inf) -> float:
    value = data.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or not lo <= value <= hi:
        raise ConfigError(f"{src}: {key} = {value!r}; expected a number in [{lo:g}, {hi:g}]")
    return float(value)


def scenario_from_dict(data: Mapping[str, Any], source: str = "<scenario>",
                       base_dir: Path | None = None) -> Scenario:
    for key in data:
        if key not in _TOP:
            raise ConfigError(f"{source}: unknown key {key!r}; expected one of {', '.join(sorted(_TOP))}")
    if data.get("format_version") != FORMAT_VERSION:
        raise ConfigError(f"{source}: format_version = {data.get('format_version')!r}; "
                          f"expected {FORMAT_VERSION}")
    name = data.get("name")
    if not isinstance(name, str) or not rl.is_safe_name(name):
        raise ConfigError(f"{source}: name = {name!r}; expected a simple name (A-Z a-z 0-9 . _ -)")
    model = load_facility()
    if "facility" in data:
        model = with_overrides(model, data["facility"], f"{source} [facility]")
    real_table = data.get("real", {})
    if not isinstance(real_table, Mapping):
        raise ConfigError(f"{source}: [real] must be a table")
    for key in real_table:
        if key not in ("facility", "trolley", "profiles"):
            raise ConfigError(f"{source}: unknown key [real] {key!r}; expected facility, trolley, "
                              f"profiles")
    real = with_overrides(model, real_table["facility"], f"{source} [real.facility]") \
        if "facility" in real_table else model
    variations = []
    for k, t in enumerate(real_table.get("trolley", [])):
        if not isinstance(t, Mapping):
            raise ConfigError(f"{source}: [[real.trolley]] #{k + 1} must be a table")
        try:
            variations.append(TrolleyVariation(**dict(t)))
        except TypeError as exc:
            raise ConfigError(f"{source}: [[real.trolley]] #{k + 1}: {exc}") from None
        except InputError as exc:
            raise ConfigError(f"{source}: [[real.trolley]] #{k + 1}: {exc}") from None
        if not 1 <= variations[-1].trolley <= real.geometry.n_trolleys:
            raise ConfigError(f"{source}: [[real.trolley]] trolley = {variations[-1].trolley}; "
                              f"expected 1..{real.geometry.n_trolleys}")
    sched = data.get("schedule")
    if not isinstance(sched, Mapping):
        raise ConfigError(f"{source}: missing [schedule] table")
    for key in sched:
        if key not in ("t_s", "speed_kmh", "sideslip_deg"):
            raise ConfigError(f"{source}: unknown key [schedule] {key!r}; expected t_s, speed_kmh, "
                              f"sideslip_deg")
    speed = sched.get("speed_kmh")
    slip = sched.get("sideslip_deg", 0.0)
    t_s = sched.get("t_s", [0.0])
    as_list = lambda v: v if isinstance(v, list) else [v]           # noqa: E731
    speed, slip, t_s = as_list(speed), as_list(slip), as_list(t_s)
    if len(speed) == 1 and len(t_s) > 1:
        speed = speed * len(t_s)
    if len(slip) == 1 and len(t_s) > 1:
        slip = slip * len(t_s)
    try:
        schedule = Schedule(tuple(float(x) for x in t_s), tuple(float(v) * KMH for v in speed),
                            tuple(float(a) * DEG for a in slip))
    except (TypeError, ValueError, InputError) as exc:
        raise ConfigError(f"{source}: [schedule]: {exc}") from None
    if min(schedule.speed_mps) < 0.0:
        raise ConfigError(f"{source}: [schedule] speed_kmh must be >= 0")
    profiles = data.get("profiles", {})
    if not isinstance(profiles, Mapping) or any(k not in _PATHS for k in profiles):
        raise ConfigError(f"{source}: [profiles] holds tables inner and outer")
    real_profiles = real_table.get("profiles", {})
    if not isinstance(real_profiles, Mapping) or any(k not in _PATHS for k in real_profiles):
        raise ConfigError(f"{source}: [real.profiles] holds tables inner and outer")
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(f"{source}: seed = {seed!r}; expected an integer >= 0")
    start = data.get("start_time_ns", 1_767_225_600_000_000_000)
    if isinstance(start, bool) or not isinstance(start, int) or start < 0:
        raise ConfigError(f"{source}: start_time_ns = {start!r}; expected an integer >= 0")
    reuse = data.get("reuse", True)
    if not isinstance(reuse, bool):
        raise ConfigError(f"{source}: reuse = {reuse!r}; expected true or false")
    scn = Scenario(
        name=name, description=str(data.get("description", "")),
        duration_s=_num(data, "duration_s", source, 60.0, 1e-3, 1e6), seed=seed,
        start_time_ns=start, dt_s=_num(data, "dt_s", source, 1e-3, 1e-5, 1e-2), reuse=reuse,
        facility=model, real_facility=real, variations=tuple(variations), schedule=schedule,
        profile_tables={k: dict(v) for k, v in profiles.items()},
        sensors=SensorConfig.from_dict(data.get("sensors"), real.geometry.n_trolleys,
                                       f"{source} [sensors]"),
        source=source, base_dir=base_dir or Path("."),
        real_profile_tables={k: dict(v) for k, v in real_profiles.items()},
        start_angle_rad=_num(data, "start_angle_deg", source, 0.0, -1e9, 1e9) * DEG)
    scn.real_profiles(seed)                 # validate the profile tables now
    return scn


def simulate_scenario(scenario: Scenario, *, seed: int | None = None,
                      duration_s: float | None = None,
                      cache_dir: str | Path | None = None) -> rl.RunLog:
    """Run a scenario's twin and its sensors: the run log ``aptlab simulate`` writes.

    Parameters
    ----------
    scenario : Scenario
    seed : int, optional
        Overrides the scenario's seed (roads and sensor noise).
    duration_s : float, optional
        Overrides the scenario's duration [s].
    cache_dir : path, optional
        Cache of steady revolutions (:mod:`aptlab.twin.steady`).

    Returns
    -------
    RunLog
        Log-format topics as the DAQ records them, the truth topics, the ``aptlab.run``
        metadata; ``facility`` is the model facility (not the "real" one simulated).
    """
    from aptlab.twin.model_run import SCENARIO_ATTACHMENT, scenario_attachment
    from aptlab.twin.sensors import apply_sensors
    from aptlab.twin.sim import Twin, TwinOptions
    from aptlab.twin.steady import DEFAULT_SETTLE_S, steady_run

    seed = scenario.seed if seed is None else int(seed)
    if seed < 0:
        raise InputError(f"seed = {seed}; expected an integer >= 0")
    duration = scenario.duration_s if duration_s is None else float(duration_s)
    if not (duration > 0.0 and math.isfinite(duration)):
        raise InputError(f"duration = {duration_s!r}; expected a positive number of seconds")
    profiles = scenario.real_profiles(seed)
    sched = scenario.schedule
    at_speed = sched.speed_mps[0] > 0.0              # the rig had been running: no start transient
    options = TwinOptions(dt_s=scenario.dt_s, start_at_speed=at_speed, start_time_ns=scenario.start_time_ns,
                          start_angle_rad=scenario.start_angle_rad,
                          pre_roll_s=DEFAULT_SETTLE_S if at_speed else 0.0)
    fac = scenario.real_facility
    t_rev = 2.0 * math.pi * fac.geometry.track_radius_m / max(sched.speed_mps[0], 1e-9)
    if scenario.reuse and scenario.is_steady and duration > DEFAULT_SETTLE_S + t_rev:
        log = steady_run(fac, profiles, sched.speed_mps[0], sched.sideslip_rad[0], duration,
                         options=options, cache_dir=cache_dir, variations=scenario.variations)
        mode = "steady reuse"
    else:
        with Twin(fac, profiles, options, scenario.variations) as twin:
            log = twin.run(duration, sched)
        mode = "full"
    run_id = rl.safe_run_id(f"{scenario.name}-seed{seed}", sanitise=True)
    log.metadata = rl.new_metadata(run_id, scenario.facility.facility_id, scenario.start_time_ns,
                                   scenario=scenario.name)
    log.facility = scenario.facility
    log.other_metadata = {**log.other_metadata,
                          "aptlab.twin": {"mode": mode, "dt_s": repr(scenario.dt_s),
                                          "seed": str(seed), "duration_s": repr(duration),
                                          "coupling": fac.suspension.coupling}}
    log = apply_sensors(log, scenario.sensors, seed)
    log.attachments[SCENARIO_ATTACHMENT] = scenario_attachment(scenario.name, seed, scenario.profile_tables,
                                                                scenario.start_angle_rad)
    return log
