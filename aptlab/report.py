"""The nightly report: one HTML page with PNG plots, written into the store.

``STORE/reports/<UTC time>/index.html``: the runs of the night and their status, the
failures and why, the stages partial runs skipped and why, the files of the incoming
folder not processed and why, the cumulative ESAL per station with tonight's share, sensor and
model health (offsets drifting at standstill, dead or stuck channels, model residuals
that grew against earlier nights, as when a damper wears out), and links to the
recordings.
"""

from __future__ import annotations

import html
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from aptlab.runlog import parse_wheel_topic
from aptlab.store import Pruned, SkippedFile, Store, skipped_stages_text, stored_damage


@dataclass
class NightSummary:
    """What one nightly invocation did."""

    found: int = 0
    already_done: int = 0
    processed: list[dict[str, Any]] = field(default_factory=list)
    failed: list[dict[str, Any]] = field(default_factory=list)
    skipped: list[SkippedFile] = field(default_factory=list)
    """The files of the incoming folder not processed (no run file, no run in it)."""
    pruned: list[Pruned] = field(default_factory=list)
    report: str | None = None

    @property
    def ok(self) -> bool:
        """Every file of the incoming folder was processed, fully or partially."""
        return not self.failed and not self.skipped

    @property
    def partial(self) -> list[dict[str, Any]]:
        """The runs processed without the stages they lacked the signals for."""
        return [r for r in self.processed if r["status"] == "partial"]


def write_night_report(store: Store, summary: NightSummary) -> Path:
    """Write the report of one nightly invocation; return the path of its index.html."""
    from aptlab.plots import pyplot, save

    plt = pyplot()

    out = store.root / "reports" / time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    out.mkdir(parents=True, exist_ok=True)
    tonight = {r["sha256"] for r in summary.processed}
    total = stored_damage(store)
    sections = [f"<h1>aptlab nightly report</h1><p>{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} "
                f"&middot; store <code>{html.escape(str(store.root))}</code></p>",
                f"<p>{summary.found} runs found, {summary.already_done} already in the store, "
                f"{len(summary.processed)} processed ({len(summary.partial)} partial), "
                f"<b>{len(summary.failed)} failed</b>; <b>{len(summary.skipped)} files not processed</b>.</p>"]
    sections.append(_runs_table(store, summary))
    sections.append(_skipped_table(summary.skipped))
    if total is not None:
        st = total.station_table()
        fig, axes = plt.subplots(2, 1, figsize=(11, 6.5), dpi=100, sharex=True)
        earlier = stored_damage(store, exclude=tonight)
        before = None if earlier is None else earlier.station_table()
        for ax, path in zip(axes, ("inner", "outer")):
            now = st[st.path == path].set_index("station").esal_dynamic
            prev = (before[before.path == path].set_index("station").esal_dynamic
                    .reindex(now.index, fill_value=0.0) if before is not None else now * 0)
            ax.bar(now.index, prev, width=1.0, color="tab:blue", label="before tonight")
            ax.bar(now.index, now - prev, bottom=prev, width=1.0, color="tab:orange", label="tonight")
            ax.set_ylabel(f"ESAL, {path} path")
            ax.grid(True, alpha=0.3)
            ax.legend(loc="upper right")
        axes[-1].set_xlabel("station (1 deg bins from +x, counter-clockwise)")
        axes[0].set_title(f"Cumulative ESAL per station ({total.equivalency.describe()})")
        save(fig, out / "esal_per_station.png")
        tot = total.totals()
        sections.append("<h2>Cumulative damage</h2><img src='esal_per_station.png' width='900'>"
                        + tot.to_html(index=False, float_format=lambda x: f"{x:.4g}"))
    sections.append(_health(store, tonight))
    if summary.pruned:
        size_mb = sum(p.size_bytes for p in summary.pruned) / 1e6
        sections.append(f"<h2>Retention</h2><p>{len(summary.pruned)} files removed ({size_mb:.1f} MB): "
                        + html.escape(", ".join(sorted({p.rule for p in summary.pruned}))) + "</p>")
    index = out / "index.html"
    index.write_text("<!doctype html><meta charset='utf-8'><title>aptlab nightly</title>"
                     "<style>body{font-family:sans-serif;max-width:1000px;margin:2em auto}"
                     "table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:2px 6px}"
                     ".failed{color:#b00}.partial{color:#a60}</style>" + "\n".join(sections), encoding="utf-8")
    return index


def _runs_table(store: Store, summary: NightSummary) -> str:
    rows = []
    for res in summary.processed + summary.failed:
        rec = store.lookup(res["sha256"])
        rrd = ""
        if rec is not None and rec.partition and res.get("recording"):
            name = Path(res["recording"]).name
            rel = Path("../..") / rec.partition / name
            rrd = (f"<a href='{html.escape(str(rel))}'>{html.escape(name)}</a>"
                   if (store.root / rec.partition / name).exists() else "removed by retention")
        q = res.get("quality") or {}
        rows.append({"run": html.escape(res["run_id"]), "status": res["status"],
                     "reason": html.escape(res.get("reason") or ""),
                     "stages skipped": html.escape(skipped_stages_text(res.get("skipped_stages"))),
                     "time_s": f"{res.get('timings_s', {}).get('total', float('nan')):.1f}",
                     "data quality": html.escape(str(q.get("worst") or "clean")),
                     "recording": rrd})
    if not rows:
        return "<p>No new runs tonight.</p>"
    table = pd.DataFrame(rows).to_html(index=False, escape=False)
    for status in ("failed", "partial"):
        table = table.replace(f"<td>{status}</td>", f"<td class='{status}'>{status}</td>")
    return "<h2>Runs</h2>" + table


def _skipped_table(skipped: list[SkippedFile]) -> str:
    """The files of the incoming folder the night did not process, with the night each
    was first named."""
    if not skipped:
        return ""
    rows = [{"file": f.source_path, "reason": f.reason,
             "since": time.strftime("%Y-%m-%d", time.gmtime(f.first_seen_ns / 1e9))} for f in skipped]
    return ("<h2 class='failed'>Files not processed</h2><p>Neither runs processed nor ignored "
            "(<code>[ingest] ignore</code>): they are named every night while they stay.</p>"
            + pd.DataFrame(rows).to_html(index=False))


HEALTH_KINDS = {"standstill_offset": "offset at standstill", "stuck": "stuck (dead) channel",
                "constant": "constant channel", "clipping": "clipping", "spike": "spikes",
                "nan": "NaN values", "gap": "gaps"}
"""Data-quality findings that speak of a sensor's health, with their wording."""

RESIDUAL_GROWTH = 2.0
RESIDUAL_FLOOR = 0.05
"""A channel whose model NRMSE tonight exceeds RESIDUAL_GROWTH times its median over the
earlier nights, and RESIDUAL_FLOOR (5% of its variation unexplained: below that the twin
is as good as the sensor's noise lets one tell), is flagged: the facility has drifted
from its model, as when a damper wears out."""


def health_tables(store: Store, tonight: set[str]) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Sensor findings of tonight's runs, and channels whose model residual grew.

    Returns (findings: topic, field, what, runs, how many findings, worst value) and (residuals: topic,
    field, tonight, earlier median, ratio), both possibly empty.
    """
    quality = store.read_table("quality")
    findings = pd.DataFrame(columns=["topic", "field", "what", "runs", "findings", "value"])
    if len(quality):
        q = quality[quality.content_sha256.isin(tonight) & quality.kind.isin(list(HEALTH_KINDS))]
        if len(q):
            findings = (q.assign(what=q.kind.map(HEALTH_KINDS))
                        .groupby(["topic", "field", "what"], dropna=False, as_index=False)
                        .agg(runs=("run", "nunique"), findings=("kind", "size"),
                             value=("value", lambda v: v.abs().max())))
    channels = store.read_table("compare_channels")
    residuals = pd.DataFrame(columns=["topic", "field", "tonight", "earlier_median", "ratio"])
    if len(channels) and "model_nrmse" in channels:
        now = channels[channels.content_sha256.isin(tonight)].groupby(["topic", "field"]).model_nrmse.median()
        before = channels[~channels.content_sha256.isin(tonight)].groupby(["topic", "field"]).model_nrmse.median()
        both = pd.concat({"tonight": now, "earlier_median": before}, axis=1).dropna()
        both = _with_shared_growth(both)
        both["ratio"] = both.tonight / both.earlier_median.clip(lower=1e-6)
        grew = ((both.tonight > RESIDUAL_GROWTH * both.earlier_median) & (both.tonight > RESIDUAL_FLOOR)
                & ~(both.tonight <= RESIDUAL_GROWTH * both.shared_tonight))
        residuals = both[grew].drop(columns="shared_tonight").sort_values("tonight", ascending=False).reset_index()
    return findings, residuals


_ALL_TROLLEYS = {"hub": "/trolley/*/hub/*", "suspension": "/trolley/*/suspension/*", "tie_rod": "/trolley/*/tie_rod"}


def _with_shared_growth(both: pd.DataFrame) -> pd.DataFrame:
    """Residuals (tonight, earlier median; by topic and field) with what the trolleys
    share told apart: per sensor kind and field seen on at least three trolleys, the
    median over them tonight (``shared_tonight``; NaN elsewhere) and a row of its own
    (topic ``/trolley/*/hub/*`` and so on, medians tonight and earlier). A channel is
    its trolley's finding only above :data:`RESIDUAL_GROWTH` times that median. The
    shaft couples the trolleys: a damper worn to 30 % on one makes the shaft speed
    ripple, and every wheel's fx then leaves 5.1-5.5 % unexplained, against 65-380 %
    on the worn trolley's own channels."""
    rows = both.reset_index()
    rows["shared_tonight"] = float("nan")
    parsed = [parse_wheel_topic(t) for t in rows.topic]
    rows["kind"] = [p[0] if p else None for p in parsed]
    rows["trolley"] = [p[1] if p else None for p in parsed]
    shared = []
    for (kind, field), group in rows[rows.kind.isin(list(_ALL_TROLLEYS))].groupby(["kind", "field"]):
        if group.trolley.nunique() >= 3:
            rows.loc[group.index, "shared_tonight"] = group.tonight.median()
            shared.append({"topic": _ALL_TROLLEYS[kind], "field": field, "tonight": group.tonight.median(),
                           "earlier_median": group.earlier_median.median(), "shared_tonight": float("nan")})
    out = pd.concat([rows.drop(columns=["kind", "trolley"]), pd.DataFrame(shared)], ignore_index=True)
    return out.set_index(["topic", "field"])


FACTOR_TOLERANCE = 0.15
"""A fitted damper, spring or tyre factor further than this from 1 is flagged [-]."""

CHANGE_SIGMAS = 3.0
"""A fitted factor further than this many of its stated sigmas from the earlier nights'
median has changed since (a damper swapped, a tyre replaced) [-]."""


def fitted_factors(store: Store, tonight: set[str]) -> pd.DataFrame:
    """Per trolley, the median of tonight's fitted factors (the twin updated to the
    strokes, :mod:`aptlab.twin.updating`) and of earlier nights', flagged CHECK where
    tonight's is further than :data:`FACTOR_TOLERANCE` from the model's, CHANGED where it
    is further than :data:`CHANGE_SIGMAS` of its sigmas from the earlier nights'."""
    fits = store.read_table("twin_update")
    cols = ["trolley", "factor", "tonight", "earlier_median", "flag"]
    if not len(fits):
        return pd.DataFrame(columns=cols)
    rows = []
    names = {"damper_scale": "damper rate", "spring_scale": "spring rate", "tyre_stiffness_scale": "tyre stiffness"}
    for (trolley,), group in fits.groupby(["trolley"]):
        now, before = group[group.content_sha256.isin(tonight)], group[~group.content_sha256.isin(tonight)]
        for col, label in names.items():
            if col not in group or not len(now):
                continue
            value = float(now[col].median())
            earlier = float(before[col].median()) if len(before) else float("nan")
            sigma = float(now[f"{col}_log_sigma"].median()) if f"{col}_log_sigma" in now else float("nan")
            flags = []
            if abs(value - 1.0) > FACTOR_TOLERANCE:
                flags.append("CHECK")
            if abs(math.log(value / earlier)) > CHANGE_SIGMAS * sigma:      # False on a first night (NaN)
                flags.append("CHANGED")
            rows.append({"trolley": int(trolley), "factor": label, "tonight": value,
                         "earlier_median": earlier, "flag": " ".join(flags)})
    return pd.DataFrame(rows, columns=cols)


def _health(store: Store, tonight: set[str]) -> str:
    findings, residuals = health_tables(store, tonight)
    factors = fitted_factors(store, tonight)
    parts = ["<h2>Sensor and model health</h2>"]
    if len(factors):
        parts.append("<h3>Suspension and tyres, fitted to the strokes</h3><p>Factors on the model's "
                     f"rates (1 = as modelled); CHECK: more than {FACTOR_TOLERANCE:.0%} off; CHANGED: more "
                     f"than {CHANGE_SIGMAS:g} sigmas from the earlier nights'.</p>"
                     + factors.to_html(index=False, float_format=lambda x: f"{x:.3f}"))
    if len(findings):
        parts.append("<h3>Sensor findings tonight</h3>" + findings.to_html(index=False, na_rep="", float_format=lambda x: f"{x:.4g}"))
    else:
        parts.append("<p>No offset, stuck, clipping, spike or gap finding tonight.</p>")
    if len(residuals):
        parts.append(f"<h3>Model residuals that grew more than {RESIDUAL_GROWTH:g}x against earlier "
                     "nights</h3><p>The facility no longer behaves as its model: check dampers, tyres "
                     "and bearings of these trolleys.</p>"
                     + residuals.to_html(index=False, float_format=lambda x: f"{x:.3g}"))
    else:
        parts.append("<p>No model residual grew against earlier nights.</p>")
    return "\n".join(parts)
