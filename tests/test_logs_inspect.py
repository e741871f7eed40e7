"""``aptlab inspect``: the real command on real files, its report and exit codes."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from aptlab.cli import main
from aptlab.cli.inspect import EXIT_CLEAN, EXIT_LOSSES, EXIT_UNREADABLE

SAMPLE = Path(__file__).resolve().parents[1] / "data" / "sample_run.mcap"


def test_clean_sample_json_report(capsys):
    assert main(["inspect", str(SAMPLE), "--json"]) == EXIT_CLEAN
    rep = json.loads(capsys.readouterr().out)
    assert rep["exit_code"] == 0 and rep["salvage"]["clean"]
    assert rep["metadata"]["run_id"] == "sample-0001" and rep["facility_id"] == "reference"
    hub = rep["topics"]["/trolley/1/hub/left"]
    assert hub["samples"] == 5000 and abs(hub["rate_hz"] - 1000.0) < 1e-9
    assert rep["attachments"]["facility.toml"] > 100
    assert isinstance(rep["quality"]["findings"], list)


def test_text_report_runs_as_a_real_command():
    out = subprocess.run([sys.executable, "-m", "aptlab", "inspect", str(SAMPLE)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "/shaft/state" in out.stdout and "salvage: clean" in out.stdout


def test_damaged_file_exits_with_losses(tmp_path, capsys):
    data = SAMPLE.read_bytes()
    path = tmp_path / "cut.mcap"
    path.write_bytes(data[: len(data) * 2 // 3])
    assert main(["inspect", str(path), "--json"]) == EXIT_LOSSES
    rep = json.loads(capsys.readouterr().out)
    assert rep["salvage"]["truncated"] and rep["salvage"]["lost"]
    assert any(f["kind"] == "lost" for f in rep["quality"]["findings"])
    assert main(["inspect", str(path)]) == EXIT_LOSSES
    assert "lost" in capsys.readouterr().out


@pytest.mark.parametrize("content", [b"", b"not a log at all"])
def test_unreadable_file_exit_code_and_one_line(tmp_path, capsys, content):
    path = tmp_path / "bad.mcap"
    path.write_bytes(content)
    assert main(["inspect", str(path)]) == EXIT_UNREADABLE
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(path) in err


def test_missing_file_is_bad_input(tmp_path, capsys):
    assert main(["inspect", str(tmp_path / "nope.mcap")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_hostile_run_id_from_a_file_is_never_a_path(tmp_path, capsys):
    from mcap.writer import Writer

    from aptlab.errors import InputError
    from aptlab.logs import read_run
    from aptlab.runlog import is_safe_name, run_path, safe_run_id

    path = tmp_path / "evil.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        w.add_metadata("aptlab.run", {"run_id": "../../x", "facility_id": "reference",
                                      "start_time_ns": "0", "software_version": "evil 1",
                                      "scenario": "", "format_version": "1"})
        w.finish()
    log = read_run(path)
    assert log.run_id == "../../x"  # kept as data, never trusted as a name
    assert any("not a safe file name" in e for e in log.salvage.events)
    with pytest.raises(InputError):
        run_path(tmp_path / "store", log.run_id, ".parquet")
    safe = safe_run_id(log.run_id, sanitise=True)
    assert is_safe_name(safe) and (tmp_path / safe).resolve().parent == tmp_path.resolve()
    assert main(["inspect", str(path)]) == EXIT_UNREADABLE      # metadata, but no sample
    assert "not a safe file name" in capsys.readouterr().out


def test_newer_format_version_is_unreadable(tmp_path, capsys):
    from mcap.writer import Writer

    path = tmp_path / "v2.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        w.add_metadata("aptlab.run", {"run_id": "R", "format_version": "2"})
        w.finish()
    assert main(["inspect", str(path)]) == EXIT_UNREADABLE
    assert "format_version = '2'" in capsys.readouterr().err
