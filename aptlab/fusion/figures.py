"""Figures of a fusion against a simulated run's truth: each wheel's error and its 2-sigma band."""

from __future__ import annotations

from pathlib import Path
from typing import Collection

import numpy as np

from aptlab.runlog import SIDES, RunLog, estimate_topic, truth_contact_topic
from aptlab.units import NS_PER_S


def write_error_bands(measured: RunLog, estimate: RunLog, out_dir: str | Path, hubs: Collection[int],
                      skip_s: float = 1.0, axes: tuple[str, ...] = ("fz_N", "fy_N")) -> list[Path]:
    """One PNG per axis (``<axis>_error.png``): a panel per wheel (trolleys down, sides
    across) with the estimate's error against the truth [N] inside its +-2 sigma band, and
    the share of samples the band covers in the title. ``hubs`` are the trolleys whose hub
    transducers the filter saw; the first ``skip_s`` seconds (the filter's start) are left out."""
    from aptlab.plots import pyplot, save

    plt = pyplot()

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    trolleys = sorted({int(name.split("/")[3]) for name in estimate.topics if name.startswith("/estimate/trolley/")})
    written = []
    for axis in axes:
        fig, grid = plt.subplots(len(trolleys), len(SIDES), figsize=(12, 2.2 * len(trolleys) + 0.6),
                                 dpi=100, sharex=True, squeeze=False)
        for row, i in enumerate(trolleys):
            for col, side in enumerate(SIDES):
                ax = grid[row, col]
                est, truth = estimate.topic(estimate_topic(i, side)), measured.topics.get(truth_contact_topic(i, side))
                keep = est.t_ns >= est.t_ns[0] + int(skip_s * NS_PER_S)
                if truth is None or not keep.any():
                    ax.set_axis_off()
                    continue
                t = (est.t_ns[keep] - est.t_ns[0]) * 1e-9
                error = est.fields[axis][keep] - np.interp(est.t_ns[keep], truth.t_ns, truth.fields[axis])
                band = 2.0 * est.fields[f"{axis}_sigma"][keep]
                ax.fill_between(t, -band, band, color="tab:blue", alpha=0.25, lw=0, label="+-2 sigma")
                ax.plot(t, error, lw=0.5, color="tab:red", label="estimate - truth")
                ax.set_title(f"trolley {i} {side}{' (hub)' if i in hubs else ''}: "
                             f"2-sigma coverage {np.mean(np.abs(error) <= band):.3f}", fontsize=9)
                ax.set_ylabel(f"{axis} error [N]")
                ax.grid(True, alpha=0.3)
        for ax in grid[-1]:
            ax.set_xlabel("time since start of run [s]")
        grid[0, 0].legend(loc="upper right", fontsize=8)
        written.append(save(fig, out / f"{axis}_error.png"))
    return written
