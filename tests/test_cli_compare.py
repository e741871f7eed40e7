"""`aptlab compare` and `aptlab evaluate` on a simulated run whose "real" rig has a worn
damper on trolley 2: the real command, on a real MCAP written by `aptlab simulate`."""

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from PIL import Image

SCENARIO = textwrap.dedent("""
    format_version = 1
    name = "worn-damper"
    duration_s = 8.0
    seed = 2
    [schedule]
    speed_kmh = 10.0
    sideslip_deg = 0.5
    [profiles.inner]
    kind = "sinusoid"
    wavelength_m = 2.5
    amplitude_m = 0.03
    [profiles.outer]
    kind = "flat"
    [sensors]
    hub_trolleys = [1, 2, 3, 4]
    [sensors.hub]
    noise = { fz_N = 300.0, fy_N = 150.0, fx_N = 150.0 }
    [[real.trolley]]
    trolley = 2
    damper_scale = 0.4
""")


def aptlab(*args):
    return subprocess.run([sys.executable, "-m", "aptlab", *map(str, args)], capture_output=True,
                          text=True, timeout=600)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("worn")
    (folder / "worn.toml").write_text(SCENARIO)
    res = aptlab("simulate", "--scenario", folder / "worn.toml", "-o", folder / "worn.mcap")
    assert res.returncode == 0, res.stderr
    return folder / "worn.mcap"


def test_compare_names_the_worn_damper_trolley(run, tmp_path):
    res = aptlab("compare", run, "--json", "--out", tmp_path)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    fz = [c for c in out["channels"] if c["field"] == "fz_N" and c["model_nrmse"] is not None]
    fz.sort(key=lambda c: c["model_nrmse"], reverse=True)
    assert {c["topic"] for c in fz[:2]} == {"/trolley/2/hub/left", "/trolley/2/hub/right"}
    assert all(s["topic"].startswith("/trolley/2/") for s in out["worst_stations"][:5])
    assert any(p.suffix == ".png" for p in tmp_path.iterdir())
    table = aptlab("compare", run, "--top", "3")
    assert table.returncode == 0 and "/trolley/2/hub" in table.stdout


def test_evaluate_reports_fusion_against_truth(run, tmp_path):
    """One evaluation (a twin, its update and the fusion: 80 s) gives the table on screen and,
    with --out, the same as --json prints in a file, the table as CSV and the error plots."""
    text = aptlab("evaluate", run, "--hide-hubs", "2", "--out", tmp_path)
    assert text.returncode == 0, text.stderr
    assert "peak loads" in text.stdout and "NEES" in text.stdout and "innovations" in text.stdout
    out = json.loads((tmp_path / "evaluation.json").read_text())
    assert out["twin_update"]["trolleys"]              # trolley 2, the worn damper, is fitted
    for f in out["twin_update"]["trolleys"]:          # what the fitted factors leave the twin's forces
        assert all(f[f"{s}_{a}_factor_sigma_N"] > 0.0 for s in ("left", "right") for a in ("fx", "fy", "fz")), f
    assert "uncertain by these factors" in text.stdout
    assert len((tmp_path / "evaluation.csv").read_text().splitlines()) == 1 + 24
    for axis in ("fz_N", "fy_N"):                  # a panel per wheel: 4 x 2, of this size
        assert Image.open(tmp_path / f"{axis}_error.png").size == (1200, 940)
    rows = {(r["trolley"], r["side"], r["axis"]): r for r in out["wheels"]}
    assert len(rows) == 24 and not rows[(2, "left", "fz_N")]["hub"]
    assert rows[(1, "left", "fz_N")]["fused_nrmse"] < 0.01
    assert "nis_mean" in out["consistency"]
    unseen = [r for r in out["wheels"] if not r["hub"] and r["axis"] == "fz_N"]
    pooled = out["pooled_without_hubs"]["fz_N"]
    assert pooled["wheels"] == len(unseen) == 2              # every trolley has hubs, 2's hidden
    assert pooled["coverage_2sigma"] == pytest.approx(np.mean([r["coverage_2sigma"] for r in unseen]))
    assert 0.0 < pooled["error_over_sigma"] < 10.0
    assert pooled["nees"] == pytest.approx(np.mean([r["nees"] for r in unseen]))
    assert pooled["peak_coverage_2sigma"] == pytest.approx(np.mean([r["peak_coverage_2sigma"] for r in unseen]))
    for r in out["wheels"]:
        assert r["nees"] > 0.0 and 0.0 <= r["peak_coverage_2sigma"] <= 1.0
    bad = aptlab("evaluate", run, "--hide-hubs", "two")
    assert bad.returncode == 2 and "--hide-hubs" in bad.stderr


def test_evaluate_takes_several_runs_together(tmp_path):
    """Two runs (3 s, seeds 2 and 5) and a file that is not there: each run evaluated
    as alone, in its own folder; each wheel over the two runs is their samples pooled;
    the missing one is named on stderr, and the exit code says a run was left out."""
    for seed in (2, 5):
        (tmp_path / f"s{seed}.toml").write_text(SCENARIO.replace("duration_s = 8.0", "duration_s = 3.0")
                                                .replace("seed = 2", f"seed = {seed}"))
        res = aptlab("simulate", "--scenario", tmp_path / f"s{seed}.toml", "-o", tmp_path / f"s{seed}.mcap")
        assert res.returncode == 0, res.stderr
    out = tmp_path / "out"
    res = aptlab("evaluate", tmp_path / "s2.mcap", tmp_path / "s5.mcap", tmp_path / "gone.mcap",
                 "--hide-hubs", "2", "--json", "--out", out)
    assert res.returncode == 2 and "gone.mcap" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    doc = json.loads(res.stdout)
    assert [r["run"] for r in doc["runs"]] == [str(tmp_path / "s2.mcap"), str(tmp_path / "s5.mcap")]
    assert json.loads((out / "evaluation.json").read_text()) == doc
    for name in ("s2", "s5"):
        assert len((out / name / "evaluation.csv").read_text().splitlines()) == 1 + 24
        assert (out / name / "fz_N_error.png").exists()
    assert len((out / "evaluation_over_runs.csv").read_text().splitlines()) == 1 + 24
    runs = [{(w["trolley"], w["side"], w["axis"]): w for w in r["wheels"]} for r in doc["runs"]]
    for w in doc["over_runs"]["wheels"]:
        key = (w["trolley"], w["side"], w["axis"])
        n = [r[key]["samples"] for r in runs]
        assert w["runs"] == 2 and w["samples"] == sum(n)
        assert w["coverage_2sigma"] == pytest.approx(np.average([r[key]["coverage_2sigma"] for r in runs], weights=n))
        assert w["error_rms_N"] == pytest.approx(np.sqrt(np.average([r[key]["error_rms_N"] ** 2 for r in runs],
                                                                    weights=n)))
    pooled = doc["over_runs"]["pooled_without_hubs"]["fz_N"]
    assert pooled["wheels"] == 2                      # trolley 2's hubs hidden
    text = aptlab("evaluate", tmp_path / "s2.mcap", tmp_path / "s5.mcap", "--hide-hubs", "2")
    assert text.returncode == 0, text.stderr
    assert "each wheel over the 2 runs" in text.stdout and text.stdout.count("NIS ") == 2
