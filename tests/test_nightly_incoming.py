"""The nightly's incoming folder as a facility's DAQ fills it: a sub-folder per day, files
with the same name in several of them, files that are no runs."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.writer import Writer

from aptlab.errors import ConfigError
from aptlab.logs import write_run
from aptlab.logs.sample import sample_runlog
from aptlab.nightly import glob_match, run_names, scan_incoming
from aptlab.pipeline import pipeline_from_dict
from aptlab.pipeline.config import IngestSettings
from aptlab.pipeline.run import no_sample_reason
from aptlab.store import Store


def aptlab(*args):
    return subprocess.run([sys.executable, "-m", "aptlab", *map(str, args)], capture_output=True,
                          text=True, timeout=600)


def write_sample(path: Path, seed: int, duration_s: float = 3.0) -> Path:
    """A short run without a run_id in its metadata, as a DAQ that names only its files writes."""
    log = sample_runlog(duration_s=duration_s, seed=seed)
    del log.metadata["run_id"]
    path.parent.mkdir(parents=True, exist_ok=True)
    write_run(path, log)
    return path


def write_foreign(path: Path) -> Path:
    """A valid MCAP file whose only channel is a DAQ's own (json on /daq/foo)."""
    stamps_ns = range(0, 20_000_000, 1_000_000)
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        channel = w.register_channel("/daq/foo", "json", w.register_schema("daq.Foo", "jsonschema", b"{}"))
        for t in stamps_ns:
            w.add_message(channel, log_time=t, publish_time=t, data=json.dumps({"x": t}).encode())
        w.finish()
    return path


@pytest.fixture(scope="module")
def fast_pipeline(tmp_path_factory):
    path = tmp_path_factory.mktemp("pipe") / "fast.toml"
    path.write_text("[stages]\ntwin = false\nrecording = false\n")
    return path


@pytest.fixture
def day_folders(tmp_path):
    """Two days of a DAQ, the store inside the folder, a hidden file, a note, a foreign log."""
    incoming = tmp_path / "incoming"
    write_sample(incoming / "2026-12-21" / "run.mcap", seed=1)
    write_sample(incoming / "2026-12-22" / "run.mcap", seed=2)
    write_sample(incoming / "2026-12-22" / "solo.mcap", seed=3)
    shutil.copy(incoming / "2026-12-21" / "run.mcap", incoming / "2026-12-22" / "again.mcap")
    (incoming / "2026-12-22" / "notes.txt").write_text("tyres changed on trolley 2\n")
    write_foreign(incoming / "2026-12-22" / "daq.mcap")
    shutil.copy(incoming / "2026-12-22" / "daq.mcap", incoming / "2026-12-21" / "daq.mcap")
    (incoming / "2026-12-22" / ".run.mcap.partial").write_bytes(b"\0" * 100)       # a copy in progress
    return incoming


def test_a_night_over_day_folders(day_folders, fast_pipeline):
    """Every usable run once under an id of its own; the note and the foreign logs named with
    their reasons, exit 3; a second night processes nothing again and names them again."""
    store = day_folders / "store"
    night = aptlab("nightly", day_folders, "--store", store, "--no-progress", "--pipeline", fast_pipeline)
    assert night.returncode == 3, night.stderr
    assert "4 runs found, 1 already in the store, 3 processed (0 partial), 0 failed; 3 files not processed" \
        in night.stdout
    notes, daq = day_folders / "2026-12-22" / "notes.txt", day_folders / "2026-12-22" / "daq.mcap"
    daq_copy = day_folders / "2026-12-21" / "daq.mcap"
    assert f"not processed: {notes}: not a run file: matches none of [ingest] patterns '**/*.mcap'" in night.stdout
    for path in (daq, daq_copy):
        assert (f"not processed: {path}: no topic of the log format: 1 foreign topic (json), map them with a "
                "channel map") in night.stdout
    assert ".partial" not in night.stdout + night.stderr and "catalog.sqlite" not in night.stdout
    with Store.open(store, create=False) as st:
        runs = {r.run_id: r for r in st.runs()}
        names = {Path(n).name for (n,) in st.db.execute("SELECT source_path FROM names")}
    assert sorted(runs) == ["2026-12-21_run", "2026-12-22_run", "solo"]
    assert {r.status for r in runs.values()} == {"done"}
    assert len({r.content_sha256 for r in runs.values()}) == 3 and "again.mcap" in names
    status = aptlab("status", "--store", store)
    assert status.returncode == 0 and "3 files not processed" in status.stdout
    assert f"{daq}: no topic of the log format: 1 foreign topic (json)" in status.stdout
    assert f"{notes}: not a run file" in status.stdout
    report = Path(night.stdout.rsplit("report: ", 1)[1].strip()).read_text()
    assert "Files not processed" in report and str(daq) in report and "not a run file" in report
    first = {r["source_path"]: r["first_seen_ns"] for r in json.loads(aptlab("status", "--store", store, "--json")
                                                                      .stdout) if r["status"] == "not_processed"}

    again = aptlab("nightly", day_folders, "--store", store, "--no-progress", "--pipeline", fast_pipeline)
    assert again.returncode == 3, again.stderr
    assert "4 already in the store, 0 processed (0 partial), 0 failed; 3 files not processed" in again.stdout
    rows = json.loads(aptlab("status", "--store", store, "--json").stdout)
    assert sorted(r["status"] for r in rows) == ["done"] * 3 + ["not_processed"] * 3     # once each
    assert {r["source_path"]: r["first_seen_ns"] for r in rows if r["status"] == "not_processed"} == first

    notes.unlink()                                   # dealt with: no longer named
    daq_copy.unlink()
    daq.rename(day_folders / "2026-12-22" / "daq.json")
    ignore = fast_pipeline.parent / "ignore.toml"
    ignore.write_text(fast_pipeline.read_text() + '[ingest]\nignore = ["**/*.json"]\n')
    third = aptlab("nightly", day_folders, "--store", store, "--no-progress", "--pipeline", ignore)
    assert third.returncode == 0, third.stdout + third.stderr
    assert "0 files not processed" in third.stdout
    assert [r["status"] for r in json.loads(aptlab("status", "--store", store, "--json").stdout)] == ["done"] * 3


def test_what_a_scan_sorts_out(day_folders):
    """Run files by pattern, quietly neither hidden files nor the store's own nor ignored ones."""
    with Store.open(day_folders / "store") as st:
        (st.root / "reports" / "x").mkdir(parents=True)
        (st.root / "reports" / "x" / "index.html").write_text("<p>")
        found = scan_incoming(day_folders, st, IngestSettings(patterns=("2026-12-22/*.mcap",),
                                                              ignore=("**/*.txt",)))
    rel = lambda p: Path(p).relative_to(day_folders).as_posix()          # noqa: E731
    assert [rel(p) for p, _, _ in found.new] == ["2026-12-22/again.mcap", "2026-12-22/daq.mcap",
                                                 "2026-12-22/run.mcap", "2026-12-22/solo.mcap"]
    assert found.others == []                 # again.mcap's twin on 2026-12-21 matches no pattern
    why = "not a run file: matches none of [ingest] patterns '2026-12-22/*.mcap'"
    assert [(rel(f.source_path), f.reason) for f in found.not_runs] == [("2026-12-21/daq.mcap", why),
                                                                         ("2026-12-21/run.mcap", why)]


def test_glob_patterns_reach_into_sub_folders():
    assert glob_match(("run.mcap",), "**/*.mcap") and glob_match(("a", "b", "run.mcap"), "**/*.mcap")
    assert glob_match(("2026-12-21", "run.mcap"), "2026-*/run.mcap")
    assert not glob_match(("run.mcap",), "*/run.mcap") and not glob_match(("a", "run.mcap"), "*.mcap")
    assert not glob_match(("a", "run.MCAP"), "**/*.mcap") and not glob_match(("a", "run.mcap.zst"), "**/*.mcap")


def test_run_ids_come_from_the_path_only_when_the_stem_collides(tmp_path):
    day1, day2, top = tmp_path / "2026-12-21" / "run.mcap", tmp_path / "2026-12-22" / "run.mcap", tmp_path / "x.mcap"
    assert run_names([(day1, "a"), (top, "b")], tmp_path, {}) == ["run", "x"]        # as before
    assert run_names([(day1, "a"), (day2, "b")], tmp_path, {}) == ["2026-12-21_run", "2026-12-22_run"]
    assert run_names([(day2, "b")], tmp_path, {"a": "run"}) == ["2026-12-22_run"]     # a later night's namesake
    assert run_names([(day1, "a")], tmp_path, {"a": "run"}) == ["run"]                 # its own row, tried again
    taken = run_names([(day2, "b")], tmp_path, {"a": "run", "c": "2026-12-22_run"})[0]
    assert taken.startswith("2026-12-22_run-") and len(taken) == len("2026-12-22_run-") + 8


@pytest.mark.parametrize("ingest,message", [
    ({"patterns": []}, r"\[ingest\] patterns = \[\]; expected an array of one or more glob patterns"),
    ({"patterns": "**/*.mcap"}, r"\[ingest\] patterns = '\*\*/\*.mcap'; expected an array"),
    ({"patterns": ["/data/*.mcap"]}, r"relative to the incoming folder"),
    ({"patterns": ["../*.mcap"]}, r"relative to the incoming folder"),
    ({"ignore": [3]}, r"\[ingest\] ignore = \[3\]; expected an array of glob patterns"),
    ({"pattern": ["*.mcap"]}, r"unknown key \[ingest\] 'pattern'; expected one of ignore, map, patterns"),
])
def test_bad_ingest_sections_are_one_line(ingest, message):
    with pytest.raises(ConfigError, match=message) as err:
        pipeline_from_dict({"ingest": ingest}, source="p.toml")
    assert "\n" not in str(err.value) and str(err.value).startswith("p.toml: ")


def test_the_ingest_section_crosses_to_a_worker():
    config = pipeline_from_dict({"ingest": {"patterns": ["*/*.mcap", "**/*.MCAP"], "ignore": ["**/*.md5"]}})
    assert pipeline_from_dict(config.to_dict()) == config
    assert config.ingest.patterns == ("*/*.mcap", "**/*.MCAP")


def test_the_reason_of_a_file_without_a_run_sums_up_its_topics():
    cdr = {f"/ros/imu/{k}": f"foreign topic (message encoding 'cdr', schema 'sensor_msgs/Imu'); {k + 1} messages"
           for k in range(12)}
    assert no_sample_reason(cdr) == ("no topic of the log format: 12 foreign topics (cdr), map them with a "
                                     "channel map")
    mixed = {"/daq/foo": "foreign topic (message encoding 'json', schema 'none')",
             "/trolley/1/hub/left": "schema 3 is not defined in the file; 40 messages", **cdr}
    assert no_sample_reason(mixed) == ("no topic of the log format: 13 foreign topics (cdr, json), map them with "
                                       "a channel map; 1 topic unread (schema 3 is not defined in the file)")
    assert no_sample_reason({}) == "no topic of the log format: the file holds no message"
