"""A real facility's logs: a night of day folders, a ROS 2 file and a CSV export read
through one channel map and a file that is no run; a vendor's protobuf log and an MDF4
file through theirs. Each run's fused forces, passes and ESAL per station equal the
native log's."""

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from aptlab.logs import read_run
from aptlab.runlog import SHAFT_STATE

from foreign_logs import ROS2_MAP, _strokes_map, write_ros2
from test_import import CSV_MAP, _csv_frame

SAMPLE = Path(__file__).resolve().parents[1] / "data" / "sample_run.mcap"
COMPARED = ("stations", "totals", "estimates", "damage_passes")
"""The store's tables of a run whose numbers must not depend on how its log was written."""


@pytest.fixture(scope="module")
def night(tmp_path_factory):
    root = tmp_path_factory.mktemp("night")
    native = read_run(SAMPLE)
    incoming = root / "incoming"
    (incoming / "2026-12-21").mkdir(parents=True)
    (incoming / "2026-12-22").mkdir()
    shutil.copy(SAMPLE, incoming / "2026-12-21" / "native.mcap")
    ros2 = write_ros2(native, incoming / "2026-12-21" / "daq.mcap")
    frame = _csv_frame(native)
    frame["t_ms"] = native.topic(SHAFT_STATE).t_ns // 1_000_000       # epoch ms: an absolute time
    frame.to_csv(incoming / "2026-12-22" / "export.csv", index=False)
    (incoming / "2026-12-22" / "operator-notes.txt").write_text("lap 3: a bird on the track\n")
    columns = CSV_MAP[CSV_MAP.index("[time]"):]                       # the same [sides]: one map for both
    (root / "daq.toml").write_text(ROS2_MAP + _strokes_map([1, 2, 3, 4]) + "\n" + columns)
    (root / "pipeline.toml").write_text('format_version = 1\n[ingest]\npatterns = ["**/*.mcap", "**/*.csv"]\n'
                                        '[twin]\nupdate = false\n[stages]\nrecording = false\n')
    store = root / "store"
    cmd = [sys.executable, "-m", "aptlab", "nightly", str(incoming), "--store", str(store),
           "--pipeline", str(root / "pipeline.toml"), "--map", str(root / "daq.toml"), "--no-progress"]
    first = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    second = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    return store, first, second


def _table(store: Path, run_id: str, name: str) -> pd.DataFrame:
    (path,) = store.glob(f"runs/*/*/run={run_id}-*/{name}.parquet")
    return pd.read_parquet(path)


def test_every_usable_run_once_and_the_rest_named(night):
    store, first, second = night
    assert first.returncode == 3, first.stdout + first.stderr
    assert "3 processed" in first.stdout and "0 failed" in first.stdout
    assert "operator-notes.txt: not a run file" in first.stdout
    assert "0 processed" in second.stdout and second.returncode == 3
    status = subprocess.run([sys.executable, "-m", "aptlab", "status", "--store", str(store)],
                            capture_output=True, text=True, timeout=120)
    assert "operator-notes.txt" in status.stdout


def test_the_catalog_records_the_map_each_run_was_read_with(night):
    import sqlite3

    store, _, _ = night
    rows = dict(sqlite3.connect(store / "catalog.sqlite").execute(
        "SELECT run_id, channel_map_json FROM runs").fetchall())
    assert rows["sample-0001"] is None                             # the native log needs none
    assert '"channel_map_name": "ros2-daq"' in rows["daq"] and '"channel_map_sha256"' in rows["export"]


@pytest.mark.parametrize("run_id", ["daq", "export"])
def test_fused_forces_and_esal_per_station_equal_the_native_logs(night, run_id):
    store, _, _ = night
    _assert_tables_equal({n: _table(store, run_id, n) for n in COMPARED},
                         {n: _table(store, "sample-0001", n) for n in COMPARED})


def test_a_bad_map_stops_the_night_before_it_starts(tmp_path):
    (tmp_path / "in").mkdir()
    bad = tmp_path / "bad.toml"
    bad.write_text(ROS2_MAP.replace('unit = "mm"', 'unit = "kg"'))
    out = subprocess.run([sys.executable, "-m", "aptlab", "nightly", str(tmp_path / "in"), "--store",
                          str(tmp_path / "store"), "--map", str(bad)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and out.stderr.count("\n") == 1
    assert "channel[6].fields.displacement_m.unit" in out.stderr and not (tmp_path / "store").exists()


@pytest.fixture(scope="module")
def quick():
    """The pipeline as the night above runs it: no twin update, no recording."""
    import dataclasses

    from aptlab.pipeline import PipelineConfig

    c = PipelineConfig()
    return dataclasses.replace(c, twin=dataclasses.replace(c.twin, update=False),
                               stages=dataclasses.replace(c.stages, recording=False))


@pytest.fixture(scope="module")
def native_tables(quick):
    from aptlab.pipeline import process_run

    return process_run(SAMPLE, quick).tables


def _assert_tables_equal(got_tables, want_tables):
    for name in COMPARED:
        want, got = want_tables[name], got_tables[name]
        assert list(got.columns) == list(want.columns) and len(got) == len(want), name
        for col in want.columns:
            if not pd.api.types.is_numeric_dtype(want[col]):
                assert (got[col] == want[col]).all(), f"{name}.{col}"
                continue
            # relative to the column's scale: a mean lateral force near 0 N is a difference of large ones
            w = want[col].to_numpy(float)
            scale = np.nanmax(np.abs(w)) if np.isfinite(w).any() else 0.0
            np.testing.assert_allclose(got[col].to_numpy(float), w, rtol=1e-9, atol=1e-9 * scale,
                                       err_msg=f"{name}.{col}")


@pytest.mark.parametrize("kind", ["protobuf", "mdf4"])
def test_a_vendor_protobuf_log_and_an_mdf4_file_give_the_native_results(kind, quick, native_tables, tmp_path):
    import dataclasses

    from aptlab.pipeline import process_run

    from foreign_logs import write_protobuf
    from test_import import MDF_MAP, _write_mdf

    native = read_run(SAMPLE)
    if kind == "protobuf":
        path, text = tmp_path / "vendor.mcap", write_protobuf(native, tmp_path / "vendor.mcap")
    else:
        path, text = tmp_path / "run.mf4", MDF_MAP
        _write_mdf(native, path)
    (tmp_path / "map.toml").write_text(text)
    config = dataclasses.replace(quick, ingest=dataclasses.replace(quick.ingest, map=str(tmp_path / "map.toml")))
    outcome = process_run(path, config)
    assert outcome.status == "done", outcome.reason
    _assert_tables_equal(outcome.tables, native_tables)


def test_damage_compare_and_replay_read_a_ros2_log_through_its_map(tmp_path):
    native = read_run(SAMPLE)
    (tmp_path / "map.toml").write_text(write_ros2(native, tmp_path / "daq.mcap"))

    def aptlab(*args):
        return subprocess.run([sys.executable, "-m", "aptlab", *map(str, args)], capture_output=True, text=True,
                              timeout=600)

    import json

    want = json.loads(aptlab("damage", SAMPLE, "--json").stdout)["per_station"]
    got = aptlab("damage", tmp_path / "daq.mcap", "--map", tmp_path / "map.toml", "--json")
    assert got.returncode == 0, got.stderr
    for w, g in zip(want, json.loads(got.stdout)["per_station"]):
        assert g["path"] == w["path"] and g["esal_dynamic_mean"] == pytest.approx(w["esal_dynamic_mean"], rel=1e-9)
    assert aptlab("damage", tmp_path / "daq.mcap").returncode == 2          # without the map: no hub topics
    compared = aptlab("compare", tmp_path / "daq.mcap", "--map", tmp_path / "map.toml", "--json")
    assert compared.returncode == 0, compared.stderr
    assert any(c["topic"] == "/trolley/1/hub/left" for c in json.loads(compared.stdout)["channels"])
    replayed = aptlab("replay", tmp_path / "daq.mcap", "--map", tmp_path / "map.toml", "-o", tmp_path / "daq.rrd")
    assert replayed.returncode == 0, replayed.stderr
    assert (tmp_path / "daq.rrd").stat().st_size > 100_000
