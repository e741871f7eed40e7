"""Study: the fusion's consistency over seeds of issue 5's class C case (not a speed benchmark).

One seed is one run: the test's 10 s of ``fusion_class_c.toml`` (hubs on trolley 1, the
"real" rig with softer tyres and a worn damper, class A construction roughness the twin
does not know), simulated, the twin run and updated, fused. Prints per seed the held-out
NIS against its band and, for trolleys 2-4, the 2-sigma coverage of fz and fy per wheel;
then, over the seeds, the pooled coverage (over the runs and at each wheel's 5 % largest
loads), the NEES, the median error over sigma and how many wheel-axis cells fall inside
90-99 %. About 45 s a seed.

    python benchmarks/fusion_seeds.py [--seeds 6 7 8 9 10 11]
"""

import argparse
import tomllib
from pathlib import Path

import numpy as np

from aptlab.pipeline import PipelineConfig, fuse_run, run_twin
from aptlab.runlog import SIDES, estimate_topic, truth_contact_topic
from aptlab.twin.scenario import scenario_from_dict, simulate_scenario

SCENARIO = Path(__file__).resolve().parents[1] / "data" / "scenarios" / "fusion_class_c.toml"
SKIP = 1000                                       # the filter's first second, as the tests
TROLLEYS = (2, 3, 4)
AXES = ("fz_N", "fy_N")


def one_seed(seed: int) -> tuple[float, tuple[float, float], dict[str, np.ndarray]]:
    """(held-out NIS, its band, per axis the (wheels, 5) array of coverage, error RMS, sigma
    median, coverage at the wheel's 5 % largest loads, NEES)."""
    scn = scenario_from_dict({**tomllib.loads(SCENARIO.read_text()), "duration_s": 10.0, "seed": seed},
                             source=str(SCENARIO))
    measured = simulate_scenario(scn)
    modelled = run_twin(measured, scn.facility, PipelineConfig())
    fused, _ = fuse_run(measured, modelled, scn.facility, PipelineConfig())
    out = {}
    for axis in AXES:
        rows = []
        for i in TROLLEYS:
            for side in SIDES:
                est = fused.estimate.topic(estimate_topic(i, side))
                truth = measured.topic(truth_contact_topic(i, side)).fields[axis][SKIP:]
                e = est.fields[axis][SKIP:] - truth
                sigma = est.fields[f"{axis}_sigma"][SKIP:]
                load = np.abs(truth - truth.mean())
                peak = load >= np.quantile(load, 0.95)
                inside = np.abs(e) <= 2 * sigma
                rows.append((np.mean(inside), np.sqrt(np.mean(e**2)), np.median(sigma), np.mean(inside[peak]),
                             np.mean((e / sigma) ** 2)))
        out[axis] = np.array(rows)
    c = fused.consistency
    return c.nis_mean, c.nis_band, out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[6, 7, 8, 9, 10, 11])
    args = parser.parse_args()
    results = []
    for seed in args.seeds:
        nis, band, out = one_seed(seed)
        results.append((nis, band, out))
        cells = " ".join(f"{axis[:2]} " + "/".join(f"{c:.2f}" for c in out[axis][:, 0]) for axis in AXES)
        inside = "inside" if band[0] <= nis <= band[1] else "outside"
        print(f"seed {seed:3d}: NIS {nis:.4f} ({inside} {band[0]:.4f}-{band[1]:.4f}) | coverage {cells}")
    print(f"{len(results)} seeds, trolleys {TROLLEYS[0]}-{TROLLEYS[-1]}: NIS inside its band in "
          f"{sum(b[0] <= n <= b[1] for n, b, _ in results)}")
    for axis in AXES:
        a = np.concatenate([out[axis] for _, _, out in results])
        cover = a[:, 0]
        print(f"  {axis}: pooled coverage {cover.mean():.3f} (peak loads {a[:, 3].mean():.3f}), NEES "
              f"{a[:, 4].mean():.2f}, median error/sigma {np.median(a[:, 1] / a[:, 2]):.2f}, "
              f"error RMS {np.sqrt(np.mean(a[:, 1] ** 2)):.1f} N, cells inside 90-99 %: "
              f"{int(np.sum((cover >= 0.90) & (cover <= 0.99)))} of {len(cover)}")


if __name__ == "__main__":
    main()
