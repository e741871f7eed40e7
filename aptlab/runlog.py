"""The run log: the one structure every stage exchanges.

Measured signals (read from an MCAP log), modelled signals (the twin) and estimated
signals (fusion) all travel as a :class:`RunLog`: named :class:`Topic` objects, each an
int64 nanosecond time axis plus float64 field arrays whose names carry their unit
(``fz_N``, ``angle_rad``). Topic and field names are those of the aptlab log format
(``docs/log-format.md``); this module holds them as constants and helpers so that no
stage spells a topic name by hand.

Pure numpy (pandas only in :meth:`Topic.to_frame`): this module never imports mcap.
Reading and writing files is :mod:`aptlab.logs`.
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterable, Mapping

import numpy as np

from aptlab.errors import InputError

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd

    from aptlab.facility import Facility

LOG_FORMAT_VERSION = 1
"""Version of the aptlab log format (metadata key ``format_version`` of ``aptlab.run``)."""

METADATA_NAME = "aptlab.run"
"""Name of the MCAP metadata record that describes the run."""

METADATA_KEYS = ("run_id", "facility_id", "start_time_ns", "start_time_iso",
                 "software_version", "scenario", "format_version")
"""Keys of the ``aptlab.run`` record, in document order (docs/log-format.md)."""

FACILITY_ATTACHMENT = "facility.toml"
"""Name of the attachment holding the facility config the run used."""

SIDES = ("left", "right")
"""Wheel sides. Travel is counter-clockwise, so left is the inner wheel."""

# --- topics ------------------------------------------------------------------------

SHAFT_STATE = "/shaft/state"
SETPOINT = "/control/setpoint"

SHAFT_FIELDS = ("angle_rad", "speed_radps", "torque_Nm", "mx_Nm", "my_Nm")
"""``/shaft/state``: unwrapped angle [rad], speed [rad/s], motor torque [N m], bearing
reaction moments about x and y [N m]."""

HUB_FIELDS = ("fx_N", "fy_N", "fz_N", "mx_Nm", "my_Nm", "mz_Nm", "az_mps2")
"""``/trolley/i/hub/side``: wheel-hub transducer forces [N] and moments [N m] at the
wheel centre in the wheel frame, hub vertical acceleration [m/s^2]."""

TIE_ROD_FIELDS = ("displacement_m", "force_N")
"""``/trolley/i/tie_rod``: displacement [m], force [N] (tension positive)."""

SUSPENSION_FIELDS = ("stroke_m",)
"""``/trolley/i/suspension/side``: suspension stroke [m]."""

SETPOINT_FIELDS = ("speed_mps", "sideslip_rad", "load_N")
"""``/control/setpoint``: speed at R [m/s], sideslip [rad], load per trolley [N]."""

CONTACT_FIELDS = ("fx_N", "fy_N", "fz_N", "mz_Nm")
"""``/truth/trolley/i/contact/side``: contact-patch forces [N] and aligning moment [N m]
(simulator ground truth only)."""

MAX_TROLLEYS = 99
"""Largest trolley index a topic name may carry."""

_KINDS: dict[str, tuple[re.Pattern[str], tuple[str, ...]]] = {
    "shaft": (re.compile(r"/shaft/state"), SHAFT_FIELDS),
    "setpoint": (re.compile(r"/control/setpoint"), SETPOINT_FIELDS),
    "hub": (re.compile(r"/trolley/([1-9][0-9]?)/hub/(left|right)"), HUB_FIELDS),
    "tie_rod": (re.compile(r"/trolley/([1-9][0-9]?)/tie_rod"), TIE_ROD_FIELDS),
    "suspension": (re.compile(r"/trolley/([1-9][0-9]?)/suspension/(left|right)"),
                   SUSPENSION_FIELDS),
    "contact": (re.compile(r"/truth/trolley/([1-9][0-9]?)/contact/(left|right)"),
                CONTACT_FIELDS),
}
KIND_FIELDS: dict[str, tuple[str, ...]] = {k: v[1] for k, v in _KINDS.items()}
"""Field names of each topic kind, in schema order."""


def _check_index(i: int) -> int:
    if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or not 1 <= i <= MAX_TROLLEYS:
        raise InputError(f"trolley index {i!r}: expected an integer 1..{MAX_TROLLEYS}")
    return int(i)


def _check_side(side: str) -> str:
    if side not in SIDES:
        raise InputError(f"wheel side {side!r}: expected one of {SIDES}")
    return side


def hub_topic(i: int, side: str) -> str:
    """Topic of the wheel-hub transducer of trolley ``i`` (1-based), ``side`` left|right."""
    return f"/trolley/{_check_index(i)}/hub/{_check_side(side)}"


def tie_rod_topic(i: int) -> str:
    """Topic of the tie rod of trolley ``i`` (1-based)."""
    return f"/trolley/{_check_index(i)}/tie_rod"


def suspension_topic(i: int, side: str) -> str:
    """Topic of the suspension stroke of trolley ``i``, wheel ``side``."""
    return f"/trolley/{_check_index(i)}/suspension/{_check_side(side)}"


def truth_contact_topic(i: int, side: str) -> str:
    """Simulator ground-truth contact forces of trolley ``i``, wheel ``side``."""
    return f"/truth/trolley/{_check_index(i)}/contact/{_check_side(side)}"


def estimate_topic(i: int, side: str) -> str:
    """Topic of fusion's contact-force estimate of trolley i, side: the contact fields
    (fz_N, fy_N, fx_N) plus ``<field>_sigma``, their standard deviations [N]. Not part of
    the log format: aptlab writes it into its own results."""
    return f"{ESTIMATE_PREFIX}trolley/{_check_index(i)}/contact/{_check_side(side)}"


TRUTH_PREFIX = "/truth/"
"""Prefix of the simulator's ground-truth topics: never read except to evaluate."""

ESTIMATE_PREFIX = "/estimate/"
"""Prefix of fusion's estimate topics (aptlab's results, not the log format)."""


def is_truth_topic(name: str) -> bool:
    """True for a simulator ground-truth topic (``/truth/...``)."""
    return name.startswith(TRUTH_PREFIX)


def parse_estimate_topic(name: str) -> tuple[int, str] | None:
    """``(trolley, side)`` of a fusion estimate topic, None for any other name."""
    if not name.startswith(ESTIMATE_PREFIX):
        return None
    wheel = parse_wheel_topic(TRUTH_PREFIX + name[len(ESTIMATE_PREFIX):])
    return None if wheel is None or wheel[0] != "contact" else (wheel[1], wheel[2])


def topic_kind(name: str) -> str | None:
    """The kind of a log-format topic (``"hub"``, ``"shaft"`` ...), None if foreign."""
    for kind, (pattern, _) in _KINDS.items():
        if pattern.fullmatch(name):
            return kind
    return None


def topic_fields(name: str) -> tuple[str, ...]:
    """Field names of a log-format topic, in schema order; InputError if foreign."""
    kind = topic_kind(name)
    if kind is None:
        raise InputError(f"topic {name!r} is not a topic of the aptlab log format")
    return KIND_FIELDS[kind]


def parse_wheel_topic(name: str) -> tuple[str, int, str | None] | None:
    """``(kind, trolley, side)`` of a per-trolley topic (side None for the tie rod)."""
    for kind, (pattern, _) in _KINDS.items():
        m = pattern.fullmatch(name)
        if m and m.groups():
            g = m.groups()
            return kind, int(g[0]), (g[1] if len(g) > 1 else None)
    return None


def standard_topics(n_trolleys: int = 4, hubs: Iterable[int] | None = None,
                    suspension: bool = True, truth: bool = False) -> dict[str, tuple[str, ...]]:
    """Topic -> fields of a full-sensor run.

    Parameters
    ----------
    n_trolleys : int
        Trolleys on the rig.
    hubs : iterable of int, optional
        Trolleys with hub transducers (default: all).
    suspension : bool
        Include the optional suspension-stroke topics.
    truth : bool
        Include the simulator's ground-truth contact topics.
    """
    hubs = range(1, n_trolleys + 1) if hubs is None else list(hubs)
    out: dict[str, tuple[str, ...]] = {SHAFT_STATE: SHAFT_FIELDS, SETPOINT: SETPOINT_FIELDS}
    for i in range(1, n_trolleys + 1):
        if i in hubs:
            for s in SIDES:
                out[hub_topic(i, s)] = HUB_FIELDS
        out[tie_rod_topic(i)] = TIE_ROD_FIELDS
        if suspension:
            for s in SIDES:
                out[suspension_topic(i, s)] = SUSPENSION_FIELDS
        if truth:
            for s in SIDES:
                out[truth_contact_topic(i, s)] = CONTACT_FIELDS
    return out


# --- names that become paths -----------------------------------------------------------

_SAFE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,127}")


def is_safe_name(value: str) -> bool:
    """True if ``value`` can be used as one path component as it is.

    Allowed: 1-128 characters from ``A-Z a-z 0-9 . _ -``, not starting with ``.`` or
    ``-``, and not containing ``..``. So no separators, no parent references, no hidden
    files, no option-like names, nothing a shell or a filesystem treats specially.
    """
    return isinstance(value, str) and bool(_SAFE.fullmatch(value)) and ".." not in value


def safe_run_id(value: str, *, sanitise: bool = False) -> str:
    """A run_id (or any name read from a file) checked for use as a path component.

    Parameters
    ----------
    value : str
        The name as read from a file (for example ``metadata["run_id"]``).
    sanitise : bool
        False (default): return ``value`` unchanged if it is safe, else raise
        InputError. True: return a safe name in any case: disallowed characters become
        ``_`` and, when anything had to change, an 8-hex-digit hash of the original is
        appended so that two different unsafe names never map to the same path.

    Returns
    -------
    str
        A name that :func:`is_safe_name` accepts.
    """
    if is_safe_name(value):
        return value
    if not sanitise:
        raise InputError(f"run_id {value!r} cannot be used as a file name "
                         "(allowed: A-Z a-z 0-9 . _ -, no leading dot, no '..', at most 128)")
    text = value if isinstance(value, str) else repr(value)
    digest = hashlib.sha1(text.encode("utf-8", "surrogatepass")).hexdigest()[:8]
    body = re.sub(r"[^A-Za-z0-9._-]", "_", text).replace("..", "__").lstrip(".-_")[:100]
    return f"{body}-{digest}" if body else f"run-{digest}"


def run_path(root: str | Path, run_id: str, suffix: str = "") -> Path:
    """``root / (run_id + suffix)``, with ``run_id`` checked by :func:`safe_run_id`.

    Raises InputError if the id is unsafe or the result would leave ``root``.
    """
    name = safe_run_id(run_id) + suffix
    if not is_safe_name(name):
        raise InputError(f"file name {name!r} (run_id {run_id!r} + {suffix!r}) is not safe")
    root = Path(root)
    path = root / name
    if path.resolve().parent != root.resolve():
        raise InputError(f"run_id {run_id!r} would leave the folder {root}")
    return path


# --- topic and run log -------------------------------------------------------------------

@dataclass(frozen=True)
class Topic:
    """One log-format topic: samples on an int64 nanosecond time axis.

    Parameters
    ----------
    name : str
        Topic name, for example ``"/trolley/1/hub/left"``.
    t_ns : numpy.ndarray
        int64 sample times [ns], non-decreasing.
    fields : dict of str to numpy.ndarray
        float64 arrays, one per field, each as long as ``t_ns``; names carry their
        unit (``fz_N``).
    """

    name: str
    t_ns: np.ndarray
    fields: dict[str, np.ndarray]

    def __post_init__(self) -> None:
        t = np.asarray(self.t_ns)
        if t.ndim != 1 or (t.size and t.dtype.kind not in "iu"):
            raise InputError(f"topic {self.name}: t_ns must be a 1-D integer array, "
                             f"got shape {t.shape} dtype {t.dtype}")
        t = t.astype(np.int64, copy=False)
        if t.size > 1 and np.any(t[1:] < t[:-1]):
            raise InputError(f"topic {self.name}: t_ns is not sorted")
        fields = {}
        for key, values in self.fields.items():
            a = np.asarray(values, dtype=np.float64)
            if a.shape != t.shape:
                raise InputError(f"topic {self.name}: field {key} has shape {a.shape}, "
                                 f"t_ns has {t.shape}")
            fields[str(key)] = a
        object.__setattr__(self, "t_ns", t)
        object.__setattr__(self, "fields", fields)

    def __len__(self) -> int:
        return int(self.t_ns.size)

    def __getitem__(self, key: str) -> np.ndarray:
        try:
            return self.fields[key]
        except KeyError:
            raise InputError(f"topic {self.name} has no field {key!r} "
                             f"(fields: {', '.join(self.fields)})") from None

    @property
    def t_s(self) -> np.ndarray:
        """Sample times [s] relative to the first sample (float64, for plots)."""
        return (self.t_ns - (self.t_ns[0] if self.t_ns.size else 0)) * 1e-9

    @property
    def span_ns(self) -> tuple[int, int] | None:
        """First and last sample time [ns], None if empty."""
        return (int(self.t_ns[0]), int(self.t_ns[-1])) if self.t_ns.size else None

    def window(self, start_ns: int | None = None, end_ns: int | None = None) -> "Topic":
        """Samples with ``start_ns <= t < end_ns`` [ns] (None: unbounded)."""
        lo = 0 if start_ns is None else int(np.searchsorted(self.t_ns, start_ns, "left"))
        hi = len(self) if end_ns is None else int(np.searchsorted(self.t_ns, end_ns, "left"))
        return Topic(self.name, self.t_ns[lo:hi], {k: v[lo:hi] for k, v in self.fields.items()})

    def to_frame(self) -> "pd.DataFrame":
        """A DataFrame indexed by ``t_ns`` (int64 [ns]), one float64 column per field."""
        import pandas as pd

        index = pd.Index(self.t_ns, name="t_ns")
        return pd.DataFrame(dict(self.fields), index=index)

    @classmethod
    def from_frame(cls, name: str, frame: "pd.DataFrame") -> "Topic":
        """Inverse of :meth:`to_frame` (the index holds t_ns [ns])."""
        return cls(name, frame.index.to_numpy(np.int64),
                   {str(c): frame[c].to_numpy(np.float64) for c in frame.columns})

    def equals(self, other: "Topic") -> bool:
        """Same name, times and fields, bit for bit (NaN equals NaN)."""
        return (self.name == other.name and np.array_equal(self.t_ns, other.t_ns)
                and list(self.fields) == list(other.fields)
                and all(np.array_equal(self.fields[k].view(np.int64),
                                       other.fields[k].view(np.int64)) for k in self.fields))


@dataclass(frozen=True)
class LostRange:
    """Data of one topic that a damaged file did not deliver.

    Samples of ``topic`` with ``start_ns <= t < end_ns`` [ns] may be missing (the range
    runs from the first lost message to the next delivered sample). ``topic`` is None
    when the damage could not be tied to topics (all topics are affected then).
    """

    topic: str | None
    start_ns: int | None
    end_ns: int | None
    reason: str
    byte_start: int
    byte_end: int

    def to_dict(self) -> dict[str, Any]:
        return {"topic": self.topic, "start_ns": self.start_ns, "end_ns": self.end_ns,
                "reason": self.reason, "byte_start": self.byte_start, "byte_end": self.byte_end}


@dataclass
class SalvageReport:
    """What reading a file recovered and what it lost.

    Attributes
    ----------
    file_size : int
        Size of the file [bytes].
    clean : bool
        True when every record was read and verified: nothing lost, nothing skipped.
    summary_used : bool
        Whether the file's summary section (chunk index) was found valid and used.
    chunks_total, chunks_ok : int
        Chunks seen and chunks whose CRC (or, without a CRC, structure) checked out.
    chunks_skipped : int
        Chunks not decompressed because the summary showed they hold no requested
        topic or lie outside the requested time window.
    messages_ok : int
        Messages delivered from verified records.
    unverified_messages : int
        Messages from records that carry no CRC (chunks written with CRC 0, messages
        outside chunks); delivered, but counted here.
    lost : list of LostRange
        Topic time ranges lost to damage.
    events : list of str
        One line per damage or oddity found, with its byte offset.
    truncated : bool
        The file ends before its footer.
    library, profile : str
        The writer's library and profile from the MCAP Header record.
    """

    file_size: int = 0
    clean: bool = True
    summary_used: bool = False
    chunks_total: int = 0
    chunks_ok: int = 0
    chunks_skipped: int = 0
    messages_ok: int = 0
    unverified_messages: int = 0
    lost: list[LostRange] = field(default_factory=list)
    events: list[str] = field(default_factory=list)
    truncated: bool = False
    library: str = ""
    profile: str = ""

    def lost_ns(self, topic: str) -> int:
        """Total time of ``topic`` lost to damage [ns] (ranges tied to all topics count)."""
        total = 0
        for r in self.lost:
            if r.topic in (topic, None) and r.start_ns is not None and r.end_ns is not None:
                total += max(0, r.end_ns - r.start_ns)
        return total

    def to_dict(self) -> dict[str, Any]:
        return {"file_size": self.file_size, "clean": self.clean,
                "summary_used": self.summary_used, "chunks_total": self.chunks_total,
                "chunks_ok": self.chunks_ok, "chunks_skipped": self.chunks_skipped,
                "messages_ok": self.messages_ok,
                "unverified_messages": self.unverified_messages,
                "truncated": self.truncated, "library": self.library,
                "profile": self.profile, "lost": [r.to_dict() for r in self.lost],
                "events": list(self.events)}


# --- what a run log may not be trusted with ------------------------------------------

SEVERITIES = ("info", "warning", "error")
"""In increasing order. ``error``: the data in the range is wrong or missing and must be
excluded; ``warning``: usable with care; ``info``: a measurement, no action."""

FINDING_KINDS = ("lost", "gap", "duplicate_time", "out_of_order", "nan", "inf", "clipping",
                 "stuck", "constant", "spike", "standstill_offset", "missing_field")
"""The kinds of problem a quality report names (checked by :mod:`aptlab.logs.quality`)."""


@dataclass(frozen=True)
class Finding:
    """One quality problem (or measurement) of one topic or field.

    Attributes
    ----------
    topic : str
    field : str or None
        None for findings about the time axis (the whole topic).
    kind : str
        One of :data:`FINDING_KINDS`.
    severity : str
        One of :data:`SEVERITIES`.
    start_ns, end_ns : int or None
        Affected time range ``[start_ns, end_ns)`` [ns]; None when unknown.
    count : int
        Samples (or events) concerned.
    value : float or None
        A measured value when the kind has one (offset [field unit], gap length [s]...).
    message : str
        One line for humans.
    """

    topic: str
    field: str | None
    kind: str
    severity: str
    start_ns: int | None
    end_ns: int | None
    count: int = 0
    value: float | None = None
    message: str = ""


@dataclass
class TopicStats:
    """Time-axis statistics of one topic."""

    n_samples: int
    start_ns: int | None
    end_ns: int | None
    rate_hz: float | None
    period_ns: float | None
    jitter_ns: float | None
    gaps: int = 0
    gap_time_ns: int = 0
    lost_ns: int = 0


@dataclass
class QualityReport:
    """Quality of every topic of a run log; see the module docstring."""

    source: str = "<memory>"
    topics: dict[str, TopicStats] = field(default_factory=dict)
    findings: list[Finding] = field(default_factory=list)

    def of(self, topic: str, field_: str | None = None, min_severity: str = "info") -> list[Finding]:
        """Findings of ``topic`` (and of ``field_``, including whole-topic ones)."""
        lvl = SEVERITIES.index(min_severity)
        return [f for f in self.findings if f.topic == topic
                and (field_ is None or f.field in (None, field_))
                and SEVERITIES.index(f.severity) >= lvl]

    def worst(self, topic: str | None = None) -> str | None:
        """Highest severity found (in ``topic``, or anywhere), None if nothing."""
        found = [SEVERITIES.index(f.severity) for f in self.findings
                 if topic is None or f.topic == topic]
        return SEVERITIES[max(found)] if found else None

    def bad_intervals(self, topic: str, field_: str | None = None,
                      min_severity: str = "error") -> list[tuple[int, int]]:
        """Merged ``[start, end)`` ranges [ns] of ``topic``/``field_`` to exclude."""
        lo, hi = -(2 ** 63), 2 ** 63 - 1  # an open end (None) runs to the end of the run
        spans = sorted((lo if f.start_ns is None else f.start_ns, hi if f.end_ns is None else f.end_ns)
                       for f in self.of(topic, field_, min_severity))
        merged: list[list[int]] = []
        for s, e in spans:
            if merged and s <= merged[-1][1]:
                merged[-1][1] = max(merged[-1][1], e)
            else:
                merged.append([s, e])
        return [(s, e) for s, e in merged]

    def good_mask(self, topic: str, t_ns: np.ndarray, field_: str | None = None,
                  min_severity: str = "error") -> np.ndarray:
        """Boolean array over ``t_ns`` [ns]: True where no finding excludes the sample."""
        t = np.asarray(t_ns, dtype=np.int64)
        good = np.ones(t.shape, dtype=bool)
        for s, e in self.bad_intervals(topic, field_, min_severity):
            good[(t >= s) & (t < e)] = False
        return good

    def to_dict(self) -> dict[str, Any]:
        return {"source": self.source,
                "topics": {k: asdict(v) for k, v in self.topics.items()},
                "findings": [asdict(f) for f in self.findings]}

    def to_json(self, indent: int | None = 1) -> str:
        """The report as JSON (integers stay exact: nanosecond times are JSON integers)."""
        return json.dumps(self.to_dict(), indent=indent, allow_nan=False)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "QualityReport":
        return cls(source=data.get("source", "<json>"),
                   topics={k: TopicStats(**v) for k, v in data.get("topics", {}).items()},
                   findings=[Finding(**f) for f in data.get("findings", [])])

    @classmethod
    def from_json(cls, text: str) -> "QualityReport":
        return cls.from_dict(json.loads(text))


@dataclass
class RunLog:
    """A test run: topics on int64 ns time, metadata, attachments, facility config.

    Attributes
    ----------
    topics : dict of str to Topic
        Log-format topics by name.
    metadata : dict of str to str
        The ``aptlab.run`` record (:data:`METADATA_KEYS`).
    attachments : dict of str to bytes
        Attachments by name (``facility.toml`` ...).
    facility : Facility or None
        Parsed from the ``facility.toml`` attachment.
    other_metadata : dict of str to dict
        Metadata records other than ``aptlab.run``, by name.
    skipped_topics : dict of str to str
        Topics in the file that were not read, with the reason (foreign topic,
        unknown encoding, not requested).
    salvage : SalvageReport or None
        What reading the file recovered and lost (None for a run log built in memory).
    quality : QualityReport or None
        The data-quality report (its checks: :mod:`aptlab.logs.quality`).
    source : str
        Where the run log came from (a path, ``"<memory>"``, ``"twin"`` ...).
    mapped_topics : dict of str to list of str
        Foreign channels read through a channel map, with the topics each one fed.
    channel_map : dict of str to str
        The channel map that fed the log's topics (its path, name and sha256); empty when
        none did.
    """

    topics: dict[str, Topic] = field(default_factory=dict)
    metadata: dict[str, str] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    facility: "Facility | None" = None
    other_metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    skipped_topics: dict[str, str] = field(default_factory=dict)
    salvage: SalvageReport | None = None
    quality: QualityReport | None = None
    source: str = "<memory>"
    mapped_topics: dict[str, list[str]] = field(default_factory=dict)
    channel_map: dict[str, str] = field(default_factory=dict)

    def topic(self, name: str) -> Topic:
        """The topic ``name``; InputError naming the available topics if absent."""
        try:
            return self.topics[name]
        except KeyError:
            raise InputError(f"{self.source}: no topic {name!r} "
                             f"(topics: {', '.join(sorted(self.topics)) or 'none'})") from None

    def add(self, topic: Topic) -> None:
        """Add or replace a topic."""
        self.topics[topic.name] = topic

    @property
    def run_id(self) -> str | None:
        """The run_id from the metadata (unchecked: use :func:`safe_run_id` for paths)."""
        return self.metadata.get("run_id")

    @property
    def span_ns(self) -> tuple[int, int] | None:
        """First and last sample time over all topics [ns], None if no samples."""
        spans = [t.span_ns for t in self.topics.values() if len(t)]
        if not spans:
            return None
        return min(s[0] for s in spans), max(s[1] for s in spans)  # type: ignore[index]

    def window(self, start_ns: int | None = None, end_ns: int | None = None) -> "RunLog":
        """A run log with every topic cut to ``start_ns <= t < end_ns`` [ns]."""
        return RunLog(topics={k: v.window(start_ns, end_ns) for k, v in self.topics.items()},
                      metadata=dict(self.metadata), attachments=dict(self.attachments),
                      facility=self.facility, other_metadata=dict(self.other_metadata),
                      skipped_topics=dict(self.skipped_topics), salvage=self.salvage,
                      quality=self.quality, source=self.source)

    def select(self, names: Iterable[str]) -> "RunLog":
        """A run log with only the topics ``names`` (those present)."""
        names = set(names)
        out = self.window()
        out.topics = {k: v for k, v in self.topics.items() if k in names}
        return out

    def n_samples(self) -> int:
        """Samples over all topics."""
        return sum(len(t) for t in self.topics.values())

    def share_clocks(self) -> "RunLog":
        """Topics with equal time stamps share one array (in place; returns self).

        A DAQ logs most topics on one clock: an hour at 1 kHz holds the same 29 MB of
        time stamps once per topic otherwise. The arrays are never written to."""
        clocks: dict[tuple[int, int, int], list[np.ndarray]] = {}
        for name, top in list(self.topics.items()):
            if len(top) == 0:
                continue
            same = clocks.setdefault((len(top), int(top.t_ns[0]), int(top.t_ns[-1])), [])
            shared = next((c for c in same if c is top.t_ns or np.array_equal(c, top.t_ns)), None)
            if shared is None:
                same.append(top.t_ns)
            elif shared is not top.t_ns:
                self.topics[name] = Topic(name, shared, top.fields)
        return self


def new_metadata(run_id: str, facility_id: str, start_time_ns: int, scenario: str = "",
                 software_version: str | None = None, **extra: str) -> dict[str, str]:
    """An ``aptlab.run`` metadata dict with every required key, as strings.

    Parameters
    ----------
    run_id : str
        Unique id of the run (checked with :func:`safe_run_id`).
    facility_id : str
        The facility's id.
    start_time_ns : int
        Start of the run, UTC epoch [ns].
    scenario : str
        Scenario name ("" for a measured run without one).
    software_version : str, optional
        Writer software and version (default: this aptlab).
    """
    import datetime as _dt

    from aptlab import __version__

    safe_run_id(run_id)
    start = int(start_time_ns)
    iso = _dt.datetime.fromtimestamp(start // 1_000_000_000, _dt.timezone.utc)
    iso_text = iso.strftime("%Y-%m-%dT%H:%M:%S") + f".{start % 1_000_000_000:09d}Z"
    md = {"run_id": run_id, "facility_id": facility_id, "start_time_ns": str(start),
          "start_time_iso": iso_text,
          "software_version": software_version or f"aptlab {__version__}",
          "scenario": scenario, "format_version": str(LOG_FORMAT_VERSION)}
    md.update({k: str(v) for k, v in extra.items()})
    return md
