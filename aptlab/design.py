"""The designer's view of a facility: the paper's regulation diagrams (Figs 5-8) and a summary.

Tables are pandas DataFrames in SI with unit-suffixed columns; plots convert to kW,
degrees and km/h at the edge, where a designer reads them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from aptlab import statics
from aptlab.facility import Facility
from aptlab.units import DEG, G_MPS2, KMH, KN, KW

SUMMARY_SPEEDS_MPS = (5.0, 10.0, 13.0, 15.0)
SUMMARY_SIDESLIPS_RAD = tuple(a * DEG for a in (0.0, 1.0, 2.0, 3.0, 5.0))
DESIGN_SIDESLIP_RAD = 3.0 * DEG
"""The paper's design target sideslip angle (Fig 6)."""


@dataclass(frozen=True)
class DesignTables:
    """The data behind the paper's Figs 5-8, one DataFrame per figure."""

    fig5_power: pd.DataFrame
    fig6_alpha_max: pd.DataFrame
    fig7_v_max: pd.DataFrame
    fig8_arm_forces: pd.DataFrame

    def items(self):
        return vars(self).items()


def design_tables(facility: Facility, n_points: int = 151) -> DesignTables:
    """Compute the regulation diagrams of a facility (eqs 1-15) on fine grids."""
    top_speed_mps = float(statics.v_max_mps(facility, 0.0))
    v = np.linspace(0.0, max(15.0, math.ceil(top_speed_mps)), n_points)
    fig5 = pd.DataFrame({
        "speed_mps": v,
        "rolling_resistance_power_W": statics.rolling_resistance_power_W(facility, v),
        "aerodynamic_power_W": statics.aerodynamic_power_W(facility, v),
        "sideslip_power_3deg_W": statics.sideslip_power_W(facility, v, DESIGN_SIDESLIP_RAD),
    })
    fig5["total_no_slip_power_W"] = fig5.rolling_resistance_power_W + fig5.aerodynamic_power_W

    v_pos = np.linspace(0.5, top_speed_mps, n_points)
    fig6 = pd.DataFrame({"speed_mps": v_pos, "alpha_max_rad": statics.alpha_max_rad(facility, v_pos)})

    alpha = np.linspace(0.0, 10.0 * DEG, n_points)
    fig7 = pd.DataFrame({"sideslip_rad": alpha, "v_max_mps": statics.v_max_mps(facility, alpha)})

    v8 = np.linspace(2.0, top_speed_mps, n_points)
    fig8 = pd.DataFrame({"speed_mps": v8, **statics.arm_forces_at_max_power_N(facility, v8)})
    return DesignTables(fig5, fig6, fig7, fig8)


def design_summary(facility: Facility) -> dict:
    """The numbers a designer checks first, SI with unit-suffixed keys (degrees added for reading)."""
    top_speed = float(statics.v_max_mps(facility, 0.0))
    v8 = np.linspace(2.0, top_speed, 400)
    forces = statics.arm_forces_at_max_power_N(facility, v8)
    i_peak = int(np.nanargmax(forces["arm_force_N"]))
    v_design = float(statics.v_max_mps(facility, DESIGN_SIDESLIP_RAD))
    moments = statics.arm_bending_moments_Nm(facility, v_design, DESIGN_SIDESLIP_RAD)
    return {
        "facility_id": facility.facility_id,
        "motor_power_W": facility.drive.motor_power_W,
        "driveline_efficiency": facility.drive.driveline_efficiency,
        "total_load_N": facility.total_load_N,
        "top_speed_no_sideslip_mps": top_speed,
        "alpha_max": [_alpha_row(facility, v) for v in SUMMARY_SPEEDS_MPS],
        "v_max": [{"sideslip_rad": a, "sideslip_deg": a / DEG,
                   "v_max_mps": float(statics.v_max_mps(facility, a))} for a in SUMMARY_SIDESLIPS_RAD],
        "peak_arm_force_at_max_power_N": float(forces["arm_force_N"][i_peak]),
        "peak_arm_force_speed_mps": float(v8[i_peak]),
        "design_point": {
            "sideslip_rad": DESIGN_SIDESLIP_RAD,
            "speed_mps": v_design,
            "arm_force_N": float(statics.arm_force_N(facility, v_design, DESIGN_SIDESLIP_RAD)),
            "lateral_acceleration_mps2": float(statics.lateral_acceleration_mps2(facility, v_design)),
            "lateral_acceleration_g": float(statics.lateral_acceleration_mps2(facility, v_design)) / G_MPS2,
            "arm_bending_vertical_plane_Nm": float(moments["vertical_plane_Nm"]),
            "arm_bending_horizontal_plane_Nm": float(moments["horizontal_plane_Nm"]),
        },
        "lateral_acceleration_at_top_speed_g":
            float(statics.lateral_acceleration_mps2(facility, top_speed)) / G_MPS2,
    }


def _alpha_row(facility: Facility, speed_mps: float) -> dict:
    alpha = float(statics.alpha_max_rad(facility, speed_mps))
    reachable = math.isfinite(alpha)
    return {"speed_mps": speed_mps, "alpha_max_rad": alpha if reachable else None,
            "alpha_max_deg": alpha / DEG if reachable else None}


def format_summary(summary: dict) -> str:
    """The summary as a plain-text table for a terminal."""
    dp = summary["design_point"]
    lines = [
        f"facility {summary['facility_id']}: motor {summary['motor_power_W'] / KW:.0f} kW, "
        f"driveline efficiency {summary['driveline_efficiency']:.2f}, "
        f"total load {summary['total_load_N'] / KN:.0f} kN",
        "",
        "  speed      alpha_max (eq 9)",
    ]
    for row in summary["alpha_max"]:
        alpha = "unreachable" if row["alpha_max_deg"] is None else f"{row['alpha_max_deg']:6.2f} deg"
        lines.append(f"  {row['speed_mps']:5.1f} m/s  {alpha}")
    lines += ["", "  sideslip   V_max (eqs 10-15)"]
    for row in summary["v_max"]:
        lines.append(f"  {row['sideslip_deg']:4.1f} deg   {row['v_max_mps']:6.2f} m/s"
                     f" ({row['v_max_mps'] / KMH:5.1f} km/h)")
    lines += [
        "",
        f"  peak arm force at full power (Fig 8): {summary['peak_arm_force_at_max_power_N'] / KN:.1f} kN"
        f" at {summary['peak_arm_force_speed_mps']:.2f} m/s",
        f"  design point {dp['sideslip_rad'] / DEG:.0f} deg at {dp['speed_mps']:.2f} m/s: "
        f"arm force {dp['arm_force_N'] / KN:.1f} kN, lateral acceleration "
        f"{dp['lateral_acceleration_g']:.2f} g",
        f"    arm bending, first estimate: {dp['arm_bending_vertical_plane_Nm'] / KN:.1f} kN m "
        f"(vertical plane), {dp['arm_bending_horizontal_plane_Nm'] / KN:.1f} kN m (horizontal, at the shaft)",
        f"  lateral acceleration at top speed {summary['top_speed_no_sideslip_mps']:.2f} m/s: "
        f"{summary['lateral_acceleration_at_top_speed_g']:.2f} g",
    ]
    return "\n".join(lines)


def write_design(facility: Facility, out_dir: str | Path) -> list[Path]:
    """Write Figs 5-8 as PNG plots with their data as CSV into ``out_dir``; return the paths."""
    from aptlab.plots import pyplot, save

    plt = pyplot()

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tables = design_tables(facility)
    written = []
    for name, table in tables.items():
        path = out / f"{name}.csv"
        table.to_csv(path, index=False, float_format="%.6g")
        written.append(path)
    summary = design_summary(facility)
    for name, draw in (("fig5_power", _plot_fig5), ("fig6_alpha_max", _plot_fig6),
                       ("fig7_v_max", _plot_fig7), ("fig8_arm_forces", _plot_fig8)):
        fig, ax = plt.subplots(figsize=(8, 5), dpi=110)
        draw(ax, getattr(tables, name), facility, summary)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=9)
        fig.text(0.99, 0.01, f"facility: {facility.facility_id}", ha="right", va="bottom",
                 fontsize=7, color="0.4")
        written.append(save(fig, out / f"{name}.png"))
    return written


def _speed_axis_kmh(ax) -> None:
    top = ax.secondary_xaxis("top", functions=(lambda v: v / KMH, lambda k: k * KMH))
    top.set_xlabel("trolley speed V [km/h]")


def _plot_fig5(ax, t: pd.DataFrame, facility: Facility, summary: dict) -> None:
    ax.plot(t.speed_mps, t.rolling_resistance_power_W / KW, label="rolling resistance, eq (4)")
    ax.plot(t.speed_mps, t.aerodynamic_power_W / KW, label="aerodynamic drag, eq (5)")
    ax.plot(t.speed_mps, t.total_no_slip_power_W / KW, "k-", lw=2, label="total without slip, eq (8)")
    ax.plot(t.speed_mps, t.sideslip_power_3deg_W / KW, "--", color="tab:red",
            label="sideslip at 3 deg, eq (6) (not in the paper's Fig 5)")
    budget_kW = (facility.drive.driveline_efficiency * facility.drive.motor_power_W
                 / facility.geometry.n_trolleys / KW)
    ax.axhline(budget_kW, color="0.3", ls=":", label=f"motor budget per trolley, eta_t P_motor / "
               f"{facility.geometry.n_trolleys} = {budget_kW:.0f} kW")
    ax.set_xlabel("trolley speed V [m/s]")
    ax.set_ylabel("power per trolley [kW]")
    ax.set_title("Power needed to move one trolley (reproduces paper Fig 5)")
    _speed_axis_kmh(ax)


def _plot_fig6(ax, t: pd.DataFrame, facility: Facility, summary: dict) -> None:
    ax.plot(t.speed_mps, t.alpha_max_rad / DEG, lw=2,
            label=f"alpha_max, eq (9), P_motor = {facility.drive.motor_power_W / KW:.0f} kW")
    v3 = summary["design_point"]["speed_mps"]
    ax.axhline(3.0, color="tab:red", ls="--", lw=1, label="design target 3 deg")
    ax.plot([v3], [3.0], "o", color="tab:red", label=f"3 deg reachable up to {v3:.2f} m/s")
    ax.set_ylim(0, min(20.0, float(np.nanmax(t.alpha_max_rad / DEG)) * 1.05))
    ax.set_xlabel("trolley speed V [m/s]")
    ax.set_ylabel("maximum sideslip angle alpha_max [deg]")
    ax.set_title("alpha_max - V regulation diagram (reproduces paper Fig 6)")
    _speed_axis_kmh(ax)


def _plot_fig7(ax, t: pd.DataFrame, facility: Facility, summary: dict) -> None:
    ax.plot(t.sideslip_rad / DEG, t.v_max_mps, lw=2, label="V_max, Cardano's rule, eqs (10)-(15)")
    ax.set_xlabel("sideslip angle alpha [deg]")
    ax.set_ylabel("maximum trolley speed V_max [m/s]")
    right = ax.secondary_yaxis("right", functions=(lambda v: v / KMH, lambda k: k * KMH))
    right.set_ylabel("V_max [km/h]")
    ax.set_title("V_max - alpha regulation diagram (reproduces paper Fig 7)")


def _plot_fig8(ax, t: pd.DataFrame, facility: Facility, summary: dict) -> None:
    ax.plot(t.speed_mps, t.side_force_N / KN, label="sideslip part C_alpha alpha_max, eq (2)")
    ax.plot(t.speed_mps, t.centrifugal_force_N / KN, label="centrifugal part m V^2 / R, eq (3)")
    ax.plot(t.speed_mps, t.arm_force_N / KN, "k-", lw=2, label="arm axial force F_y,tot, eq (1)")
    ax.plot(t.speed_mps, t.friction_limit_N / KN, ":", color="tab:red",
            label="friction limit of the sideslip part, mu_max W (eq 2 over-predicts above)")
    ax.set_xlabel("trolley speed V [m/s]")
    ax.set_ylabel("force along one arm [kN]")
    ax.set_title("Arm axial forces at full motor power (reproduces paper Fig 8)")
    _speed_axis_kmh(ax)
