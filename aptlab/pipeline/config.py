"""The pipeline definition (``pipelines/nightly.toml``): which stages run, and how."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Mapping

from aptlab import config as cfg
from aptlab.damage import LoadEquivalency
from aptlab.errors import ConfigError
from aptlab.units import INCH

PIPELINE_FORMAT_VERSION = 1
"""Version of the pipeline definition's format (its key ``format_version``)."""


def _is_relative_glob(pattern: str) -> bool:
    """A glob pattern relative to the incoming folder: names (with ``*``, ``?``,
    ``[...]``) and ``**`` between ``/``, no empty name, no ``..``, not absolute."""
    return bool(pattern) and not pattern.startswith("/") and all(p and p != ".." for p in pattern.split("/"))


_GLOBS = "glob patterns relative to the incoming folder, like \"**/*.mcap\""


@dataclass(frozen=True)
class IngestSettings:
    """Which files of the incoming folder are runs (:func:`aptlab.nightly.scan_incoming`)."""

    patterns: tuple[str, ...] = cfg.texts(("**/*.mcap",), "files that are runs: glob patterns relative to "
                                          "the incoming folder (** any number of folders)",
                                          valid=_is_relative_glob, expected=f"an array of one or more {_GLOBS}",
                                          nonempty=True)
    map: str = cfg.text("", doc="channel map that reads foreign logs and CSV or MDF4 exports (docs/log-format.md "
                        "section 13); empty: none")
    ignore: tuple[str, ...] = cfg.texts((), "files that are no runs and need no mention (a DAQ's side "
                                        "files): glob patterns as for patterns", valid=_is_relative_glob,
                                        expected=f"an array of {_GLOBS}")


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
    update_fit: str = cfg.choice("finite-differences", ("finite-differences", "space-mapping"),
                                 "how the update's sensitivities are found: the full twin's finite differences "
                                 "at every step (23-24 twin runs a cold run), or at a held setpoint the trolleys' "
                                 "vertical model anchored to 2-3 full twin runs, differences only at the end "
                                 "(5-6 twin runs; aptlab.twin.surrogate)")
    cache_dir: str = cfg.text("", "folder where the twin keeps the steady revolutions it simulated, for later "
                              "runs of the same rig and setpoint; empty: none (the nightly uses STORE/cache/twin)")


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
        """The load equivalency these settings define (the slab thickness in SI)."""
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
    twin_cache_GB: float = cfg.quantity(0.0, 1e6, "GB", "keep the most recently used twin revolutions within",
                                        default=2.0)


@dataclass(frozen=True)
class PipelineConfig:
    """A pipeline definition (``pipelines/nightly.toml``)."""

    ingest: IngestSettings = IngestSettings()
    stages: StageSettings = StageSettings()
    twin: TwinSettings = TwinSettings()
    damage: DamageSettings = DamageSettings()
    recording: RecordingSettings = RecordingSettings()
    run: RunSettings = RunSettings()
    retention: RetentionSettings = RetentionSettings()
    source: str = field(default="<defaults>", compare=False)

    def to_dict(self) -> dict[str, Any]:
        """The definition as :func:`pipeline_from_dict` reads it (what crosses to a worker)."""
        out: dict[str, Any] = {"format_version": PIPELINE_FORMAT_VERSION}
        for name in _PIPELINE_SECTIONS:
            out[name] = asdict(getattr(self, name))
        return out


_PIPELINE_SECTIONS = {"ingest": IngestSettings, "stages": StageSettings, "twin": TwinSettings,
                      "damage": DamageSettings, "recording": RecordingSettings, "run": RunSettings,
                      "retention": RetentionSettings}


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
