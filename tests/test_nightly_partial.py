"""A run that lacks what a stage needs is processed without that stage: partial, with its
damage from the hub transducers, exactly as `aptlab damage` counts it."""

import json
import sqlite3
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from aptlab.logs import write_run
from aptlab.logs.sample import sample_runlog
from aptlab.runlog import SETPOINT
from aptlab.store import SCHEMA_VERSION, Store, StoreError, stored_damage


def aptlab(*args):
    return subprocess.run([sys.executable, "-m", "aptlab", *map(str, args)], capture_output=True,
                          text=True, timeout=600)


@pytest.fixture(scope="module")
def no_setpoints(tmp_path_factory):
    """A run whose DAQ did not log the setpoints: hub transducers, shaft, strokes, no /control/setpoint."""
    log = sample_runlog(duration_s=4.0, seed=21)
    del log.topics[SETPOINT]
    path = tmp_path_factory.mktemp("in") / "no-setpoints.mcap"
    write_run(path, log)
    return path


def test_a_run_without_setpoints_is_partial_with_the_damage_of_its_hubs(no_setpoints, tmp_path):
    store = tmp_path / "store"
    night = aptlab("nightly", no_setpoints.parent, "--store", store, "--no-progress")      # every stage on
    assert night.returncode == 0, night.stdout + night.stderr
    assert "1 processed (1 partial), 0 failed; 0 files not processed" in night.stdout
    assert (f"partial: {no_setpoints}: twin: no {SETPOINT} samples: the twin needs the run's setpoints; "
            "compare: needs the twin; fusion: needs the twin") in night.stdout
    [row] = json.loads(aptlab("status", "--store", store, "--json").stdout)
    assert row["status"] == "partial" and row["stages_skipped"].startswith(f"twin: no {SETPOINT} samples")
    report = Path(night.stdout.rsplit("report: ", 1)[1].strip()).read_text()
    assert "<td class='partial'>partial</td>" in report and "the twin needs the run&#x27;s setpoints" in report

    one = aptlab("damage", no_setpoints, "--out", tmp_path / "damage")
    assert one.returncode == 0, one.stderr
    with Store.open(store, create=False) as st:
        [rec] = st.runs()
        tables = st.run_tables(rec, ("stations", "estimates", "compare_channels", "fusion"))
        assert list(tables) == ["stations"]                    # no twin: no estimates, comparison, fusion
        assert list((st.root / rec.partition).glob("*.rrd"))   # the recording still runs
        pd.testing.assert_frame_equal(tables["stations"], pd.read_parquet(tmp_path / "damage" / "stations.parquet"),
                                      check_exact=True)
        once = stored_damage(st).station_table()

    again = aptlab("nightly", no_setpoints.parent, "--store", store, "--no-progress")
    assert again.returncode == 0 and "1 already in the store, 0 processed" in again.stdout
    with Store.open(store, create=False) as st:
        pd.testing.assert_frame_equal(stored_damage(st).station_table(), once, check_exact=True)
    cumulative = json.loads(aptlab("damage", "--store", store, "--json").stdout)
    assert cumulative["totals"] == json.loads(aptlab("damage", no_setpoints, "--json").stdout)["totals"]


V1_RUNS = """CREATE TABLE runs (
    content_sha256 TEXT PRIMARY KEY, run_id TEXT NOT NULL, facility_id TEXT NOT NULL, run_date TEXT NOT NULL,
    partition TEXT, source_path TEXT NOT NULL, size_bytes INTEGER NOT NULL,
    status TEXT NOT NULL CHECK (status IN ('running','done','done_with_losses','failed')),
    reason TEXT, started_at_ns INTEGER NOT NULL, finished_at_ns INTEGER, timings_json TEXT, quality_json TEXT,
    software_version TEXT NOT NULL, attempts INTEGER NOT NULL DEFAULT 1);
CREATE TABLE names (source_path TEXT NOT NULL, content_sha256 TEXT NOT NULL REFERENCES runs(content_sha256),
    seen_at_ns INTEGER NOT NULL, PRIMARY KEY (source_path, content_sha256));
CREATE TABLE rig_states (content_sha256 TEXT PRIMARY KEY REFERENCES runs(content_sha256),
    facility_id TEXT NOT NULL, state_json TEXT NOT NULL);
INSERT INTO runs VALUES ('aaaa', 'run-1', 'reference', '2026-12-12',
    'runs/facility=reference/date=2026-12-12/run=run-1-aaaa', '/in/run-1.mcap', 10, 'done', NULL, 1, 2, '{}', '{}',
    'aptlab 0.1.0', 1);
INSERT INTO names VALUES ('/in/run-1.mcap', 'aaaa', 1);
INSERT INTO rig_states VALUES ('aaaa', 'reference', '{"fits": 1}');
"""
"""A catalog as aptlab wrote it before partial runs (schema 1, user_version 0)."""


def test_an_earlier_catalog_is_migrated_and_a_later_one_refused(tmp_path):
    root = tmp_path / "store"
    root.mkdir()
    with sqlite3.connect(root / "catalog.sqlite") as db:
        db.executescript(V1_RUNS)
    with Store.open(root) as st, st.write_lock():
        assert st.db.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
        assert [(r.run_id, r.status) for r in st.runs()] == [("run-1", "done")]
        assert st.rig_states() == {"reference": {"fits": 1}}
        st.begin_run("b" * 64, "run-2", "reference", "2026-12-13", "/in/run-2.mcap", 10)
        rec = st.finish_run("b" * 64, {"stations": pd.DataFrame({"station": [0]})},
                            skipped_stages={"twin": "no setpoints"})
        assert rec.status == "partial"
        assert st.db.execute("PRAGMA foreign_key_check").fetchall() == []
        st.db.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 1}")
    with pytest.raises(StoreError, match=f"catalog schema {SCHEMA_VERSION + 1} is of a later aptlab"):
        Store.open(root)
