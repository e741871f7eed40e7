"""The damage of one or more runs: passes, ESAL per station and wheel path, spectra, rainflow.

Each pass becomes an equivalent number of 80 kN / 18 kip standard axle loads (ESAL)
through a load equivalency factor (:mod:`aptlab.damage.equivalency`); ESAL, pass counts
and load statistics are tabulated per station and wheel path; each wheel's full load
history is cycle-counted (:mod:`aptlab.damage.fatigue`) for a Miner's-sum fatigue view.

Additivity. :class:`DamageResult` keeps the passes themselves (sorted canonically) and
the rainflow residues, so ``damage(A) + damage(B) == damage(A then B)`` holds exactly, in
either order of the sum, and nights can be summed. (One floating-point caveat for the
rainflow part: where two candidate cycles have ranges that compare equal although their
points differ in the last bit, which one is counted may depend on the split; the counts
then differ in the last bit of a mean, nowhere else.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
import pandas as pd

from aptlab.damage.equivalency import LoadEquivalency
from aptlab.damage.passes import (PATHS, PassReport, PassSettings, _in_ranges, _merge_ranges,
                                  _sort_passes, find_passes)
from aptlab.damage.fatigue import Rainflow, miner_table, rainflow, range_histogram
from aptlab.damage.sources import excluded_ranges, shaft_angle, source_topic, wheel_forces
from aptlab.errors import InputError
from aptlab.hubload import hub_contact_topics
from aptlab.units import KN, LBF

MEPDG_SINGLE_AXLE_LB = np.arange(3000.0, 40001.0, 1000.0)
"""MEPDG single-axle load categories [lb]: 3,000 to 40,000 lb by 1,000 lb (NCHRP 1-37A)."""


def _group_order_stats(group: np.ndarray, x: np.ndarray, n_groups: int,
                       percentiles: Sequence[float]):
    """Per-group min, max and percentiles (linear, as numpy.percentile), vectorized."""
    # lexsort((x, group)) as two stable sorts: by value, then by group (radix sort on a
    # small integer type), several times faster than lexsort on (float, int64)
    by_x = np.argsort(x, kind="stable")
    small = group.astype(np.int16 if n_groups <= np.iinfo(np.int16).max else np.int32)
    order = by_x[np.argsort(small[by_x], kind="stable")]
    xs, gs = x[order], group[order]
    cnt = np.bincount(gs, minlength=n_groups)
    first = np.cumsum(cnt) - cnt
    has = cnt > 0
    mn = np.full(n_groups, np.nan)
    mx = np.full(n_groups, np.nan)
    pq = np.full((n_groups, len(percentiles)), np.nan)
    if xs.size:
        mn[has] = xs[first[has]]
        mx[has] = xs[first[has] + cnt[has] - 1]
        for i, q in enumerate(percentiles):
            pos = (q / 100.0) * (cnt[has] - 1)
            lo = np.floor(pos).astype(np.int64)
            hi = np.minimum(lo + 1, cnt[has] - 1)
            frac = pos - lo
            a, b = xs[first[has] + lo], xs[first[has] + hi]
            pq[has, i] = a + frac * (b - a)
    return mn, mx, pq


@dataclass(frozen=True, eq=False)
class DamageResult:
    """Passes, report and rainflow counts of one or more runs; results add exactly.

    Build it with :func:`damage_from_arrays` or :func:`damage_from_runlog`; add results of
    consecutive records or of several nights with ``+`` (or ``sum``). Tables are computed
    from the passes on demand, so they do not depend on how the runs were split or in which
    order they were added.

    Attributes
    ----------
    passes : dict of numpy arrays
        One entry per pass (see :func:`find_passes`), in canonical order.
    report : PassReport
    rainflow : dict
        ``(trolley, path) -> Rainflow`` of the wheel's vertical load history [N].
    n_stations : int
    static_axle_load_N : float
        Nominal static load of one trolley's axle [N] (``trolley.static_load_N``).
    equivalency : LoadEquivalency
    path_radius_m : tuple of float
        Radii of the inner and outer wheel paths [m] (for plots), or NaN.
    source : str
        Which wheel forces were used ("hub", "twin", "fused", "arrays", ...).
    """

    passes: dict[str, np.ndarray]
    report: PassReport
    rainflow: dict[tuple[int, str], Rainflow]
    n_stations: int
    static_axle_load_N: float
    equivalency: LoadEquivalency = LoadEquivalency()
    path_radius_m: tuple[float, float] = (math.nan, math.nan)
    source: str = "arrays"
    runs: tuple[str, ...] = ()

    # ---- algebra --------------------------------------------------------------------
    def __add__(self, other: "DamageResult") -> "DamageResult":
        if other == 0:
            return self
        if not isinstance(other, DamageResult):
            return NotImplemented
        for name in ("n_stations", "static_axle_load_N", "equivalency"):
            if getattr(self, name) != getattr(other, name):
                raise InputError(f"cannot add damage results with different {name}: "
                                 f"{getattr(self, name)!r} and {getattr(other, name)!r}")
        passes = _sort_passes({k: np.concatenate((v, other.passes[k]), axis=0)
                               for k, v in self.passes.items()})
        rf = dict(self.rainflow)
        for key, value in other.rainflow.items():
            rf[key] = rf[key] + value if key in rf else value
        source = self.source if self.source == other.source else "mixed"
        return replace(self, passes=passes, report=self.report + other.report,
                       rainflow=dict(sorted(rf.items())), source=source,
                       runs=tuple(sorted(set(self.runs) | set(other.runs))))

    def __radd__(self, other):
        if other == 0:
            return self
        return self.__add__(other)

    def with_equivalency(self, equivalency: LoadEquivalency) -> "DamageResult":
        """The same passes under another load equivalency."""
        return replace(self, equivalency=equivalency)

    # ---- per-pass values ------------------------------------------------------------
    @property
    def n_passes(self) -> int:
        return int(self.passes["t_ns"].size)

    def pass_table(self) -> pd.DataFrame:
        """One row per pass: trolley, station, t_ns, speed, wheel and axle loads [N]."""
        p = self.passes
        return pd.DataFrame({
            "trolley": p["trolley"], "station": p["station"], "t_ns": p["t_ns"],
            "speed_radps": p["speed_radps"],
            "fz_inner_N": p["fz_N"][:, 0], "fz_outer_N": p["fz_N"][:, 1],
            "fy_inner_N": p["fy_N"][:, 0], "fy_outer_N": p["fy_N"][:, 1],
            "axle_load_N": p["fz_N"].sum(axis=1),
        })

    def _esal_wheel(self) -> np.ndarray:
        """(P, 2) ESAL of each wheel pass: LEF of the equivalent axle 2 x wheel load."""
        return self.equivalency(2.0 * self.passes["fz_N"])

    # ---- tables ---------------------------------------------------------------------
    def station_table(self, percentiles: Sequence[float] = (50.0, 95.0, 99.0)) -> pd.DataFrame:
        """Per station and wheel path (``inner``, ``outer``, and ``axle`` = both).

        Columns: ``passes``; ``esal_dynamic`` (sum of LEF of the measured loads; a wheel
        path counts LEF(2 x wheel load), the axle LEF(inner + outer));
        ``esal_static`` (the same passes at the static load: LEF(static axle load)
        each); ``esal_ratio`` = dynamic / static; ``dlc`` = std / mean of the pass
        loads (dynamic load coefficient, population std); ``load_mean_N``,
        ``load_std_N``, ``load_min_N``, ``load_max_N``, ``load_p{q}_N`` (wheel loads for
        paths, axle loads for ``axle``); ``fy_mean_N``, ``fy_absmax_N`` (lateral force;
        sum of both wheels for ``axle``).
        """
        n = self.n_stations
        station = self.passes["station"]
        fz, fy = self.passes["fz_N"], self.passes["fy_N"]
        lef_static = float(self.equivalency(np.array([self.static_axle_load_N]))[0])
        esal_w = self._esal_wheel()
        loads = {"inner": (fz[:, 0], esal_w[:, 0], fy[:, 0]),
                 "outer": (fz[:, 1], esal_w[:, 1], fy[:, 1]),
                 "axle": (fz.sum(axis=1), self.equivalency(fz.sum(axis=1)), fy.sum(axis=1))}
        by_station = np.argsort(station, kind="stable")
        frames = []
        for path, (load, esal, lat) in loads.items():
            cnt = np.bincount(station, minlength=n)
            s1 = np.bincount(station, weights=load, minlength=n)
            with np.errstate(invalid="ignore", divide="ignore"):
                mean = s1 / cnt
                dev = load - mean[station]      # two passes: no cancellation in the variance
                std = np.sqrt(np.bincount(station, weights=dev * dev, minlength=n) / cnt)
            e_dyn = np.bincount(station, weights=esal, minlength=n)
            e_sta = cnt * lef_static
            df = pd.DataFrame({"station": np.arange(n), "path": path, "passes": cnt,
                               "esal_dynamic": e_dyn, "esal_static": e_sta})
            with np.errstate(invalid="ignore", divide="ignore"):
                df["esal_ratio"] = e_dyn / e_sta
                df["dlc"] = std / mean
            df["load_mean_N"] = mean
            df["load_std_N"] = std
            mn, mx, pq = _group_order_stats(station, load, n, percentiles)
            fin = np.isfinite(lat)
            n_fin = np.bincount(station, weights=fin.astype(float), minlength=n)
            lat0 = np.where(fin, lat, 0.0)
            with np.errstate(invalid="ignore", divide="ignore"):
                fy_mean = np.where((n_fin == cnt) & (cnt > 0),
                                   np.bincount(station, weights=lat0, minlength=n) / cnt, np.nan)
            fy_absmax = np.full(n, np.nan)
            has = cnt > 0
            if has.any():
                first = (np.cumsum(cnt) - cnt)[has]
                fy_absmax[has] = np.maximum.reduceat(np.abs(lat0)[by_station], first)
            fy_absmax = np.where(n_fin == cnt, fy_absmax, np.nan)
            df["load_min_N"] = mn
            df["load_max_N"] = mx
            for i, q in enumerate(percentiles):
                df[f"load_p{q:g}_N"] = pq[:, i]
            df["fy_mean_N"] = fy_mean
            df["fy_absmax_N"] = fy_absmax
            frames.append(df)
        return pd.concat(frames, ignore_index=True)

    def totals(self) -> pd.DataFrame:
        """Per-run totals per wheel path and for the axle: passes, ESAL, ratio, DLC, peak."""
        fz = self.passes["fz_N"]
        lef_static = float(self.equivalency(np.array([self.static_axle_load_N]))[0])
        esal_w = self._esal_wheel()
        rows = []
        for path, load, esal in (("inner", fz[:, 0], esal_w[:, 0]),
                                 ("outer", fz[:, 1], esal_w[:, 1]),
                                 ("axle", fz.sum(axis=1), self.equivalency(fz.sum(axis=1)))):
            n = load.size
            e_dyn = float(np.sum(esal))
            e_sta = n * lef_static
            mean = float(load.mean()) if n else math.nan
            std = float(load.std()) if n else math.nan
            rows.append({"path": path, "passes": n, "esal_dynamic": e_dyn, "esal_static": e_sta,
                         "esal_ratio": e_dyn / e_sta if e_sta else math.nan,
                         "dlc": std / mean if n and mean else math.nan,
                         "load_mean_N": mean, "load_max_N": float(load.max()) if n else math.nan})
        return pd.DataFrame(rows)

    def load_spectrum_mepdg(self) -> pd.DataFrame:
        """Axle-load spectrum per station in the MEPDG single-axle categories.

        One row per station, one column per category ``"3000_lb"`` ... ``"40000_lb"``
        (NCHRP 1-37A / AASHTOWare Pavement ME single axles: 3,000 to 40,000 lb by
        1,000 lb). Category L counts axles with L - 500 <= load < L + 500 lb (L is the
        bin's nominal, central load); lighter axles go to the 3,000 lb category and
        heavier ones to the 40,000 lb one, so every pass is counted once. Check the bin
        convention of the Pavement ME version the spectrum is fed to.
        """
        load_lb = self.passes["fz_N"].sum(axis=1) / LBF
        k = np.clip(np.floor((load_lb - 2500.0) / 1000.0).astype(np.int64), 0,
                    MEPDG_SINGLE_AXLE_LB.size - 1)
        n, nb = self.n_stations, MEPDG_SINGLE_AXLE_LB.size
        counts = np.bincount(self.passes["station"] * nb + k, minlength=n * nb).reshape(n, nb)
        df = pd.DataFrame(counts, columns=[f"{int(v)}_lb" for v in MEPDG_SINGLE_AXLE_LB])
        df.insert(0, "station", np.arange(n))
        return df

    def load_spectrum_kN(self, what: str = "axle") -> pd.DataFrame:
        """Spectrum per station in 1 kN bins (long format, non-empty bins only).

        Parameters
        ----------
        what : {"axle", "wheel", "lateral"}
            Axle loads (inner + outer fz); wheel loads per path; lateral forces fy per
            path (signed: y left in the wheel frame, i.e. towards the centre).

        Returns
        -------
        DataFrame with ``station``, ``path`` ("axle", "inner", "outer"), ``bin_lo_kN``
        (bin [lo, lo + 1) kN) and ``count``.
        """
        fz, fy = self.passes["fz_N"], self.passes["fy_N"]
        if what == "axle":
            series = [("axle", fz.sum(axis=1))]
        elif what == "wheel":
            series = [("inner", fz[:, 0]), ("outer", fz[:, 1])]
        elif what == "lateral":
            series = [("inner", fy[:, 0]), ("outer", fy[:, 1])]
        else:
            raise InputError(f"load_spectrum_kN: what = {what!r}; expected axle, wheel or lateral")
        frames = []
        station_all = self.passes["station"]
        for path, x in series:
            ok = np.isfinite(x)
            if not ok.any():
                continue
            b = np.floor(x[ok] / KN).astype(np.int64)
            lo, nb = int(b.min()), int(b.max() - b.min()) + 1
            cnt = np.bincount(station_all[ok] * nb + (b - lo), minlength=self.n_stations * nb)
            key = np.flatnonzero(cnt)
            frames.append(pd.DataFrame({"station": key // nb, "path": path,
                                        "bin_lo_kN": key % nb + lo, "count": cnt[key]}))
        if not frames:
            return pd.DataFrame({"station": pd.Series(dtype=np.int64), "path": pd.Series(dtype=str),
                                 "bin_lo_kN": pd.Series(dtype=np.int64),
                                 "count": pd.Series(dtype=np.int64)})
        return pd.concat(frames, ignore_index=True)

    def lateral_spectrum(self) -> pd.DataFrame:
        """Lateral-force spectra per station and wheel path in 1 kN bins."""
        return self.load_spectrum_kN("lateral")

    def rainflow_table(self, m: float = 4.0, reference_range_N: float | None = None,
                       cycles_at_reference: float = 1.0) -> pd.DataFrame:
        """Rainflow counts and Miner's sum per wheel (ASTM E1049-85; :func:`miner_table`).

        Parameters
        ----------
        m : float
            S-N exponent [-].
        reference_range_N : float, optional
            S_ref [N]; default the static wheel load (half the static axle load), so
            that with ``cycles_at_reference = 1`` the Miner's sum reads as the number of
            0-to-static-load cycles of equal damage.
        cycles_at_reference : float
            N_ref [-].
        """
        ref = 0.5 * self.static_axle_load_N if reference_range_N is None else reference_range_N
        return miner_table(self.rainflow, m, ref, cycles_at_reference)

    def rainflow_histogram(self, bin_N: float = 1e3) -> pd.DataFrame:
        """Cycle counts per wheel in load-range bins of ``bin_N`` [N] (:func:`range_histogram`)."""
        return range_histogram(self.rainflow, bin_N)


    def timeline(self, t_ns) -> dict[str, np.ndarray]:
        """Cumulative ESAL per station at the instants ``t_ns`` (K,) [ns], for a recording.

        Returns a dict with ``t_ns`` (K,), ``esal_inner`` and ``esal_outer`` (K,
        n_stations): ESAL of the passes with ``t <= t_ns[k]`` on each wheel path; and
        ``spectrum_kN`` (bin centres [kN]) with ``spectrum_counts``: the axle-load
        spectrum of the whole result in 1 kN bins. The keys are the fields of
        ``aptlab.recording.DamageTimeline``.
        """
        t = np.asarray(t_ns, dtype=np.int64)
        if t.ndim != 1 or np.any(np.diff(t) < 0):
            raise InputError("timeline: t_ns must be a sorted 1-D array of int64 [ns]")
        n, k = self.n_stations, t.size
        slot = np.searchsorted(t, self.passes["t_ns"], side="left")   # first snapshot >= pass
        esal = self._esal_wheel()
        out: dict[str, np.ndarray] = {"t_ns": t}
        for side, path in enumerate(PATHS):
            inc = np.bincount(slot * n + self.passes["station"], weights=esal[:, side],
                              minlength=(k + 1) * n).reshape(k + 1, n)
            out[f"esal_{path}"] = np.cumsum(inc[:k], axis=0)
        axle = self.passes["fz_N"].sum(axis=1)
        if axle.size:
            b = np.floor(axle / KN).astype(np.int64)
            counts = np.bincount(b - b.min())
            out["spectrum_kN"] = b.min() + np.arange(counts.size) + 0.5
            out["spectrum_counts"] = counts
        else:
            out["spectrum_kN"] = np.empty(0)
            out["spectrum_counts"] = np.empty(0, np.int64)
        return out

    # ---- persistence ------------------------------------------------------------------
    def to_tables(self) -> dict[str, Any]:
        """Everything needed to rebuild the result, as DataFrames plus a JSON-able dict.

        Keys: ``passes`` (one row per pass), ``cycles`` (full rainflow cycles per wheel),
        ``residues`` (rainflow residue points per wheel, in order), ``meta`` (settings,
        report, sources). :meth:`from_tables` inverts it exactly, so results stored
        night by night (Parquet keeps float64 bit for bit) can be read back and summed.
        """
        p = self.passes
        passes = pd.DataFrame({"trolley": p["trolley"], "station": p["station"],
                               "crossing": p["crossing"], "t_ns": p["t_ns"],
                               "speed_radps": p["speed_radps"],
                               "fz_inner_N": p["fz_N"][:, 0], "fz_outer_N": p["fz_N"][:, 1],
                               "fy_inner_N": p["fy_N"][:, 0], "fy_outer_N": p["fy_N"][:, 1]})
        cyc, res, spans = [], [], {}
        for (trolley, path), rf in self.rainflow.items():
            cyc.append(pd.DataFrame({"trolley": trolley, "path": path, "range_N": rf.ranges,
                                     "mean_N": rf.means}))
            res.append(pd.DataFrame({"trolley": trolley, "path": path,
                                     "index": np.arange(rf.residue.size), "value_N": rf.residue}))
            spans[f"{trolley}/{path}"] = [rf.first_t_ns, rf.last_t_ns]
        empty_c = pd.DataFrame({"trolley": pd.Series(dtype=np.int64), "path": pd.Series(dtype=str),
                                "range_N": pd.Series(dtype=float), "mean_N": pd.Series(dtype=float)})
        empty_r = pd.DataFrame({"trolley": pd.Series(dtype=np.int64), "path": pd.Series(dtype=str),
                                "index": pd.Series(dtype=np.int64), "value_N": pd.Series(dtype=float)})
        eq = {f.name: getattr(self.equivalency, f.name) for f in fields(self.equivalency)}
        meta = {"n_stations": self.n_stations, "static_axle_load_N": self.static_axle_load_N,
                "equivalency": eq, "path_radius_m": list(self.path_radius_m),
                "source": self.source, "runs": list(self.runs), "report": self.report.to_dict(),
                "rainflow_spans_ns": spans}
        return {"passes": passes, "cycles": pd.concat(cyc, ignore_index=True) if cyc else empty_c,
                "residues": pd.concat(res, ignore_index=True) if res else empty_r, "meta": meta}

    @classmethod
    def from_tables(cls, tables: Mapping[str, Any]) -> "DamageResult":
        """Inverse of :meth:`to_tables`."""
        try:
            meta, pt = tables["meta"], tables["passes"]
            passes = {"trolley": pt["trolley"].to_numpy(np.int64),
                      "station": pt["station"].to_numpy(np.int64),
                      "crossing": pt["crossing"].to_numpy(np.int64),
                      "t_ns": pt["t_ns"].to_numpy(np.int64),
                      "speed_radps": pt["speed_radps"].to_numpy(float),
                      "fz_N": np.column_stack([pt["fz_inner_N"].to_numpy(float),
                                               pt["fz_outer_N"].to_numpy(float)]).reshape(-1, 2),
                      "fy_N": np.column_stack([pt["fy_inner_N"].to_numpy(float),
                                               pt["fy_outer_N"].to_numpy(float)]).reshape(-1, 2)}
            rf = {}
            cyc, res = tables["cycles"], tables["residues"]
            for key, span in meta["rainflow_spans_ns"].items():
                trolley, path = int(key.split("/")[0]), key.split("/")[1]
                c = cyc[(cyc.trolley == trolley) & (cyc.path == path)]
                r = res[(res.trolley == trolley) & (res.path == path)].sort_values("index")
                rf[(trolley, path)] = Rainflow(c["range_N"].to_numpy(float),
                                               c["mean_N"].to_numpy(float),
                                               r["value_N"].to_numpy(float),
                                               None if span[0] is None else int(span[0]),
                                               None if span[1] is None else int(span[1]))
            return cls(passes=passes, report=PassReport(**meta["report"]),
                       rainflow=dict(sorted(rf.items())), n_stations=int(meta["n_stations"]),
                       static_axle_load_N=float(meta["static_axle_load_N"]),
                       equivalency=LoadEquivalency(**meta["equivalency"]),
                       path_radius_m=tuple(float(x) for x in meta["path_radius_m"]),
                       source=str(meta["source"]), runs=tuple(meta["runs"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"damage tables: not a stored damage result ({exc})") from None

    def station_headlines(self) -> pd.DataFrame:
        """Per wheel path and the axle, what one station of the pavement received: the
        mean and the largest number of passes and of dynamic and static ESAL over the
        stations, the station the most dynamic ESAL went to, and the mean dynamic/static
        ratio of the stations that were passed (a pavement engineer's per-station view
        of :meth:`totals`, which add all stations up)."""
        st = self.station_table()
        rows = []
        for path, g in st.groupby("path", sort=False):
            passed = g[g.passes > 0]
            worst = g.loc[g.esal_dynamic.idxmax()] if len(passed) else None
            rows.append({"path": path, "passes_mean": float(g.passes.mean()), "passes_max": int(g.passes.max()),
                         "esal_dynamic_mean": float(g.esal_dynamic.mean()),
                         "esal_dynamic_max": float(g.esal_dynamic.max()),
                         "esal_dynamic_max_station": int(worst.station) if worst is not None else -1,
                         "esal_static_mean": float(g.esal_static.mean()),
                         "esal_ratio_mean": float(passed.esal_ratio.mean()) if len(passed) else math.nan})
        return pd.DataFrame(rows)

    def summary(self, top: int = 5) -> dict[str, Any]:
        """Plain-data summary (for JSON): totals, report, most damaged stations."""
        st = self.station_table()
        axle = st[st.path == "axle"].sort_values("esal_dynamic", ascending=False)
        return {
            "source": self.source,
            "runs": list(self.runs),
            "equivalency": self.equivalency.describe(),
            "n_stations": self.n_stations,
            "static_axle_load_N": self.static_axle_load_N,
            "totals": self.totals().to_dict(orient="records"),
            "per_station": self.station_headlines().to_dict(orient="records"),
            "report": self.report.to_dict(),
            "top_stations": axle.head(top)[["station", "passes", "esal_dynamic",
                                            "esal_static", "esal_ratio", "dlc",
                                            "load_max_N"]].to_dict(orient="records"),
        }


def damage_from_arrays(t_ns, shaft_angle_rad, fz_N, fy_N=None, *, n_stations: int = 360,
                       static_axle_load_N: float, n_trolleys: int | None = None,
                       trolleys: Sequence[int] | None = None,
                       exclude: Iterable[tuple[int, int]] | None = None,
                       exclude_by_trolley: Mapping[int, Iterable[tuple[int, int]]] | None = None,
                       equivalency: LoadEquivalency = LoadEquivalency(),
                       settings: PassSettings = PassSettings(),
                       with_rainflow: bool = True,
                       path_radius_m: tuple[float, float] = (math.nan, math.nan),
                       source: str = "arrays", run_id: str | None = None) -> DamageResult:
    """Damage of one record given as plain arrays (see :func:`find_passes` for the layout).

    ``static_axle_load_N`` is the nominal static load of one trolley's axle [N], for the
    static ESAL. The rainflow counts use each wheel's whole fz history, less the samples
    in excluded ranges (``exclude`` and the trolley's ``exclude_by_trolley``) and NaN
    samples.
    """
    if not (math.isfinite(static_axle_load_N) and static_axle_load_N > 0.0):
        raise InputError(f"static_axle_load_N = {static_axle_load_N!r}; expected a load > 0 N")
    exclude = [] if exclude is None else list(exclude)
    exclude_by_trolley = {int(k): list(v) for k, v in (exclude_by_trolley or {}).items()}
    passes, report = find_passes(t_ns, shaft_angle_rad, fz_N, fy_N, n_stations=n_stations,
                                 n_trolleys=n_trolleys, trolleys=trolleys, exclude=exclude,
                                 exclude_by_trolley=exclude_by_trolley, settings=settings)
    passes = _sort_passes(passes)
    fz = np.asarray(fz_N, dtype=float)
    if fz.ndim == 2:
        fz = fz[None]
    trolleys = list(range(1, fz.shape[0] + 1)) if trolleys is None else [int(i) for i in trolleys]
    rf: dict[tuple[int, str], Rainflow] = {}
    if with_rainflow:
        t = np.asarray(t_ns).astype(np.int64)
        for row, trolley in enumerate(trolleys):
            keep = ~_in_ranges(t, *_merge_ranges(exclude + exclude_by_trolley.get(trolley, [])))
            for side, path in enumerate(PATHS):
                x = fz[row, side]
                ok = keep & np.isfinite(x)
                rf[(trolley, path)] = rainflow(x[ok], t[ok] if ok.any() else None)
    return DamageResult(passes=passes, report=report, rainflow=dict(sorted(rf.items())),
                        n_stations=int(n_stations), static_axle_load_N=float(static_axle_load_N),
                        equivalency=equivalency, path_radius_m=tuple(path_radius_m),
                        source=source, runs=(run_id,) if run_id else ())


def damage_from_runlog(runlog, facility, source: str = "hub", *,
                       equivalency: LoadEquivalency = LoadEquivalency(),
                       settings: PassSettings | None = None,
                       min_speed_mps: float = 0.5,
                       exclude: Iterable[tuple[int, int]] | None = None,
                       with_rainflow: bool = True,
                       run_id: str | None = None) -> DamageResult:
    """Damage of a run log (:class:`aptlab.runlog.RunLog`) on a facility.

    Parameters
    ----------
    runlog : RunLog
        Needs ``/shaft/state`` with ``angle_rad`` (unwrapped) and, per trolley, the
        wheel-force topics of ``source`` with ``fz_N`` (``fy_N`` if present). Trolleys
        without them (not every trolley has hub transducers) are left out; at least one
        is needed. Wheel forces on another time base are interpolated onto the shaft's.
    facility : aptlab.facility.Facility
        Stations, trolleys, static load and path radii.
    source : {"hub", "twin", "fused", "truth"}
        Whose wheel forces (:data:`~aptlab.damage.sources.SOURCE_TOPICS`); the result's
        ``source`` says which. Hub forces act at the wheel centre: they are carried to
        the contact patch by adding the wheel below the transducer
        (:func:`aptlab.hubload.contact_from_hub`: its weight, its vertical inertia from
        the hub's ``az_mps2`` and the centripetal term).
    equivalency : LoadEquivalency
    settings : PassSettings, optional
        Pass rules; by default built from ``min_speed_mps``.
    min_speed_mps : float
        Creep threshold as a speed at the trolley centre radius [m/s].
    exclude : iterable of (start_ns, end_ns), optional
        Further excluded time ranges [ns]. Besides these, the ranges the run log's
        quality report marks as errors (shaft angle: all trolleys; a wheel's fz: its
        trolley) and those a damaged file lost (``runlog.salvage``) are excluded.
    run_id : str, optional
        Names the run in the result (default: the run log's metadata ``run_id``).
    """
    source_topic(source)
    t, theta = shaft_angle(runlog)
    geo = facility.geometry
    if settings is None:
        settings = PassSettings(min_speed_radps=max(min_speed_mps, 0.0) / geo.track_radius_m)
    # a hub transducer does not weigh the wheel below it: its forces carried to the contact patch
    forces = hub_contact_topics(runlog, facility) if source == "hub" else runlog
    trolleys, fz, fy = wheel_forces(forces, source, geo.n_trolleys, t)
    if run_id is None:
        meta = getattr(runlog, "metadata", None) or {}
        run_id = meta.get("run_id") if isinstance(meta, Mapping) else None
    excluded, by_trolley = excluded_ranges(runlog, source, trolleys, exclude)
    return damage_from_arrays(
        t, theta, fz, fy, n_stations=geo.n_stations,
        static_axle_load_N=facility.trolley.static_load_N, n_trolleys=geo.n_trolleys,
        trolleys=trolleys, exclude=excluded, exclude_by_trolley=by_trolley,
        equivalency=equivalency, settings=settings,
        with_rainflow=with_rainflow,
        path_radius_m=(geo.inner_path_radius_m, geo.outer_path_radius_m),
        source=source, run_id=run_id)
