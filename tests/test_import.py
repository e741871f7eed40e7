"""``aptlab import``: the sample run exported as a facility's CSV and MDF4 files, imported back."""

import datetime as dt
import hashlib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from aptlab.cli import main
from aptlab.logs import read_run
from aptlab.logs.importing import IMPORT_METADATA, read_table
from aptlab.logs.sample import SAMPLE_START_NS
from aptlab.runlog import SETPOINT, SHAFT_STATE, SIDES, hub_topic, suspension_topic, tie_rod_topic
from aptlab.units import KMH

from test_logs_channelmap import _assert_same_daq_topics

SAMPLE = Path(__file__).resolve().parents[1] / "data" / "sample_run.mcap"
HUBS = {"fx_N": "Fx", "fy_N": "Fy", "fz_N": "Fz", "mx_Nm": "Mx", "my_Nm": "My", "mz_Nm": "Mz", "az_mps2": "Az"}
CSV_SIDE = {"left": "L", "right": "R"}


@pytest.fixture(scope="module")
def native():
    return read_run(SAMPLE)


def _trolleys(log, prefix):
    return sorted({int(n.split("/")[2]) for n in log.topics if n.startswith(prefix)})


# --- a CSV export: its own names, kN, mm, degrees, km/h, time in ms from the start ------------

CSV_MAP = """\
format_version = 1
name = "csv-daq"

[sides]
L = "left"
R = "right"

[time]
column = "t_ms"
unit = "ms"

[[column]]
name = "theta_deg"
to = "/shaft/state"
field = "angle_rad"
unit = "deg"

[[column]]
name = "omega"
to = "/shaft/state"
field = "speed_radps"

[[column]]
name = "torque_kNm"
to = "/shaft/state"
field = "torque_Nm"
unit = "kN*m"

[[column]]
name = "bearing_Mx"
to = "/shaft/state"
field = "mx_Nm"

[[column]]
name = "bearing_My"
to = "/shaft/state"
field = "my_Nm"

[[column]]
name = "v_set_kmh"
to = "/control/setpoint"
field = "speed_mps"
unit = "km/h"

[[column]]
name = "slip_set_deg"
to = "/control/setpoint"
field = "sideslip_rad"
unit = "deg"

[[column]]
name = "load_set_kN"
to = "/control/setpoint"
field = "load_N"
unit = "kN"

[[column]]
name = "TieRod{i}_x_mm"
to = "/trolley/{i}/tie_rod"
field = "displacement_m"
unit = "mm"

[[column]]
name = "TieRod{i}_F_kN"
to = "/trolley/{i}/tie_rod"
field = "force_N"
unit = "kN"

[[column]]
name = "Stroke_T{i}_{side}"
to = "/trolley/{i}/suspension/{side}"
field = "stroke_m"
unit = "mm"
""" + "".join(f"""
[[column]]
name = "{short}_T{{i}}_{{side}}"
to = "/trolley/{{i}}/hub/{{side}}"
field = "{field}"
unit = "{'kN' if field.endswith('_N') else ''}"
""" for field, short in HUBS.items())


def _csv_frame(log):
    """The log's DAQ topics as one table on a 1 kHz time column in ms from the start."""
    shaft = log.topic(SHAFT_STATE)
    t_ms = (shaft.t_ns - SAMPLE_START_NS) // 1_000_000
    cols = {"t_ms": t_ms, "theta_deg": np.degrees(shaft["angle_rad"]), "omega": shaft["speed_radps"],
            "torque_kNm": shaft["torque_Nm"] / 1e3, "bearing_Mx": shaft["mx_Nm"], "bearing_My": shaft["my_Nm"]}
    sp = log.topic(SETPOINT)
    rows = np.searchsorted(shaft.t_ns, sp.t_ns)
    assert np.array_equal(shaft.t_ns[rows], sp.t_ns)            # set points fall on rows; empty cells between
    for name, values in (("v_set_kmh", sp["speed_mps"] / KMH), ("slip_set_deg", np.degrees(sp["sideslip_rad"])),
                         ("load_set_kN", sp["load_N"] / 1e3)):
        cols[name] = np.full(len(shaft), np.nan)
        cols[name][rows] = values
    for i in _trolleys(log, "/trolley/"):
        cols[f"TieRod{i}_x_mm"] = log.topic(tie_rod_topic(i))["displacement_m"] * 1e3
        cols[f"TieRod{i}_F_kN"] = log.topic(tie_rod_topic(i))["force_N"] / 1e3
        for s in SIDES:
            cols[f"Stroke_T{i}_{CSV_SIDE[s]}"] = log.topic(suspension_topic(i, s))["stroke_m"] * 1e3
            if hub_topic(i, s) in log.topics:
                hub = log.topic(hub_topic(i, s))
                for field, short in HUBS.items():
                    scale = 1e3 if field.endswith("_N") else 1.0
                    cols[f"{short}_T{i}_{CSV_SIDE[s]}"] = hub[field] / scale
    return pd.DataFrame(cols)


@pytest.fixture(scope="module")
def csv_run(native, tmp_path_factory):
    folder = tmp_path_factory.mktemp("csv")
    _csv_frame(native).to_csv(folder / "run.csv", index=False)
    (folder / "map.toml").write_text(CSV_MAP)
    return folder / "run.csv", folder / "map.toml"


def test_csv_export_imports_as_the_native_log(native, csv_run, tmp_path, capsys):
    path, map_path = csv_run
    out = tmp_path / "run.mcap"
    assert main(["import", str(path), "--map", str(map_path), "-o", str(out),
                 "--start", "2026-12-11T00:00:00Z"]) == 0
    assert str(out) in capsys.readouterr().out
    log = read_run(out)
    _assert_same_daq_topics(native, log)
    assert log.salvage.clean
    assert log.metadata["run_id"] == "run" and log.metadata["scenario"] == "import"
    assert log.metadata["start_time_ns"] == str(SAMPLE_START_NS)
    assert log.facility is not None and log.facility.facility_id == "reference"
    record = log.other_metadata[IMPORT_METADATA]
    assert record["file"] == "run.csv" and record["file_format"] == "csv"
    assert record["file_sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    assert record["channel_map"] == str(map_path) and record["channel_map_name"] == "csv-daq"
    assert record["channel_map_sha256"] == hashlib.sha256(map_path.read_bytes()).hexdigest()


def test_the_default_output_sits_beside_the_file_and_is_not_overwritten(csv_run, tmp_path, capsys):
    src, map_path = csv_run
    path = tmp_path / "R2026-12-11.csv"
    path.write_bytes(src.read_bytes())
    args = ["import", str(path), "--map", str(map_path), "--start", "2026-12-11T00:00:00Z",
            "--run-id", "night-7", "--facility", str(Path(__file__).resolve().parents[1] / "data" / "facility.toml")]
    assert main(args) == 0
    log = read_run(tmp_path / "R2026-12-11.mcap")
    assert log.run_id == "night-7"
    before = (tmp_path / "R2026-12-11.mcap").stat().st_mtime_ns
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert "R2026-12-11.mcap: exists; pass --force" in err and len(err.splitlines()) == 1
    assert (tmp_path / "R2026-12-11.mcap").stat().st_mtime_ns == before
    assert main(args + ["--force"]) == 0


def test_csv_with_iso_8601_times_keeps_nanoseconds(tmp_path):
    path = tmp_path / "iso.csv"
    path.write_text("time,rod_x,rod_F\n"
                    "2026-12-11T00:00:00.000000001Z,0.5,10\n"
                    "2026-12-11T01:00:00.000000002+01:00,0.75,\n"       # the same day, an hour east
                    "2026-12-11 00:00:00.25,,12.5\n")                    # no zone: UTC
    cmap = tmp_path / "map.toml"
    cmap.write_text('[time]\ncolumn = "time"\n\n[[column]]\nname = "rod_x"\nto = "/trolley/2/tie_rod"\n'
                    'field = "displacement_m"\nunit = "mm"\n\n[[column]]\nname = "rod_F"\n'
                    'to = "/trolley/2/tie_rod"\nfield = "force_N"\n')
    log = read_table(path, cmap)
    rod = log.topic(tie_rod_topic(2))
    assert rod.t_ns.tolist() == [SAMPLE_START_NS + 1, SAMPLE_START_NS + 2, SAMPLE_START_NS + 250_000_000]
    np.testing.assert_array_equal(rod["displacement_m"], [0.5e-3, 0.75e-3, np.nan])
    np.testing.assert_array_equal(rod["force_N"], [10.0, np.nan, 12.5])
    assert log.metadata["start_time_ns"] == str(SAMPLE_START_NS + 1)     # the first time, without --start


def test_integer_epoch_nanoseconds_and_a_strptime_format(tmp_path):
    cmap = '[time]\ncolumn = "t"\n{}\n[[column]]\nname = "F"\nto = "/trolley/1/tie_rod"\nfield = "force_N"\n'
    (tmp_path / "ns.toml").write_text(cmap.format('unit = "ns"'))
    t = [SAMPLE_START_NS + 1, SAMPLE_START_NS + 3]                       # beyond 2^53: exact only as integers
    (tmp_path / "ns.csv").write_text("t,F\n" + "".join(f"{x},1.0\n" for x in t))
    assert read_table(tmp_path / "ns.csv", tmp_path / "ns.toml").topic(tie_rod_topic(1)).t_ns.tolist() == t
    (tmp_path / "s.toml").write_text(cmap.format('unit = "s"'))
    (tmp_path / "s.csv").write_text("t,F\n1796947200.123456,1.0\n1796947200.5000001,1.0\n")   # a float is 240 ns off
    assert read_table(tmp_path / "s.csv", tmp_path / "s.toml").topic(tie_rod_topic(1)).t_ns.tolist() == [
        SAMPLE_START_NS + 123_456_000, SAMPLE_START_NS + 500_000_100]
    (tmp_path / "fmt.toml").write_text(cmap.format('format = "%d/%m/%Y %H:%M:%S.%f"'))
    (tmp_path / "fmt.csv").write_text("t,F\n11/12/2026 00:00:00.000001,1.0\n")
    log = read_table(tmp_path / "fmt.csv", tmp_path / "fmt.toml")
    assert log.topic(tie_rod_topic(1)).t_ns.tolist() == [SAMPLE_START_NS + 1000]


# --- an MDF4 file: channels with units, the start in the header, trolleys counted from 0 ------

MDF_SIDE = {"left": "inner", "right": "outer"}
FZ_OFFSET_KN = 0.25

MDF_MAP = f"""\
format_version = 1
name = "mdf4-daq"
trolleys = {{ 0 = 1, 1 = 2, 2 = 3, 3 = 4 }}
sides = {{ inner = "left", outer = "right" }}

[[column]]
name = "Shaft.angle"
to = "/shaft/state"
field = "angle_rad"

[[column]]
name = "Shaft.speed"
to = "/shaft/state"
field = "speed_radps"

[[column]]
name = "Shaft.torque"
to = "/shaft/state"
field = "torque_Nm"

[[column]]
name = "Shaft.Mx"
to = "/shaft/state"
field = "mx_Nm"

[[column]]
name = "Shaft.My"
to = "/shaft/state"
field = "my_Nm"

[[column]]
name = "Set.speed"
to = "/control/setpoint"
field = "speed_mps"

[[column]]
name = "Set.slip"
to = "/control/setpoint"
field = "sideslip_rad"

[[column]]
name = "Set.load"
to = "/control/setpoint"
field = "load_N"

[[column]]
name = "Rod{{i}}.x"
to = "/trolley/{{i}}/tie_rod"
field = "displacement_m"

[[column]]
name = "Rod{{i}}.F"
to = "/trolley/{{i}}/tie_rod"
field = "force_N"
gain = 2.0

[[column]]
name = "Susp{{i}}.{{side}}"
to = "/trolley/{{i}}/suspension/{{side}}"
field = "stroke_m"
unit = "mm"

[[column]]
name = "Hub{{i}}.{{side}}.Fz"
to = "/trolley/{{i}}/hub/{{side}}"
field = "fz_N"
unit = "kN"
sign = -1
offset = {FZ_OFFSET_KN}
""" + "".join(f"""
[[column]]
name = "Hub{{i}}.{{side}}.{short}"
to = "/trolley/{{i}}/hub/{{side}}"
field = "{field}"
""" for field, short in HUBS.items() if field != "fz_N")


def _write_mdf(log, path):
    from asammdf import MDF, Signal

    shaft = log.topic(SHAFT_STATE)
    t = (shaft.t_ns - SAMPLE_START_NS) / 1e9                       # the master: seconds from the start
    fast = [Signal(shaft["angle_rad"], t, name="Shaft.angle", unit="rad"),
            Signal(shaft["speed_radps"] * 60 / (2 * np.pi), t, name="Shaft.speed", unit="rpm"),
            Signal(shaft["torque_Nm"] / 1e3, t, name="Shaft.torque", unit="kN*m"),
            Signal(shaft["mx_Nm"], t, name="Shaft.Mx", unit="N*m"),
            Signal(shaft["my_Nm"], t, name="Shaft.My", unit="N*m")]
    for i in _trolleys(log, "/trolley/"):
        rod = log.topic(tie_rod_topic(i))
        fast += [Signal(rod["displacement_m"] * 1e3, t, name=f"Rod{i - 1}.x", unit="mm"),
                 Signal(rod["force_N"] / 2, t, name=f"Rod{i - 1}.F", unit="N")]
        for s in SIDES:
            base = f"{i - 1}.{MDF_SIDE[s]}"
            fast.append(Signal(log.topic(suspension_topic(i, s))["stroke_m"] * 1e3, t, name=f"Susp{base}", unit="mm"))
            if hub_topic(i, s) in log.topics:
                hub = log.topic(hub_topic(i, s))
                for field, short in HUBS.items():
                    kn = field.endswith("_N")
                    values = hub[field] / (1e3 if kn else 1.0)
                    if field == "fz_N":                                  # z down, with a bridge offset
                        values = -values - FZ_OFFSET_KN
                    fast.append(Signal(values, t, name=f"Hub{base}.{short}",
                                       unit="kN" if kn else ("N*m" if field.endswith("_Nm") else "m/s^2")))
    sp = log.topic(SETPOINT)
    t_sp = (sp.t_ns - SAMPLE_START_NS) / 1e9
    slow = [Signal(sp["speed_mps"] / KMH, t_sp, name="Set.speed", unit="km/h"),
            Signal(np.degrees(sp["sideslip_rad"]), t_sp, name="Set.slip", unit="deg"),
            Signal(sp["load_N"] / 1e3, t_sp, name="Set.load", unit="kN")]
    mdf = MDF(version="4.10")
    mdf.header.start_time = dt.datetime(2026, 12, 11, tzinfo=dt.timezone.utc)
    mdf.append(fast, comment="1 kHz")
    mdf.append(slow, comment="set points")
    mdf.save(path, overwrite=True)
    mdf.close()


@pytest.fixture(scope="module")
def mdf_run(native, tmp_path_factory):
    folder = tmp_path_factory.mktemp("mdf")
    _write_mdf(native, folder / "run.mf4")
    (folder / "map.toml").write_text(MDF_MAP)
    return folder / "run.mf4", folder / "map.toml"


def test_mdf4_file_imports_as_the_native_log(native, mdf_run, tmp_path):
    path, map_path = mdf_run
    out = tmp_path / "run.mcap"
    assert main(["import", str(path), "--map", str(map_path), "-o", str(out)]) == 0
    log = read_run(out)
    _assert_same_daq_topics(native, log)
    assert log.metadata["start_time_ns"] == str(SAMPLE_START_NS)        # the header's start
    assert log.other_metadata[IMPORT_METADATA]["file_format"] == "mdf4"


def test_mdf4_time_channel_in_epoch_ns_and_invalid_samples(tmp_path):
    from asammdf import MDF, Signal

    t_ns = SAMPLE_START_NS + 1 + np.arange(3, dtype=np.int64) * 100_000_000
    mdf = MDF(version="4.10")
    mdf.append([Signal(t_ns, t_ns * 0.0, name="t_abs", unit="ns"),
                Signal(np.array([1.0, 2.0, 3.0]), t_ns * 0.0, name="F", unit="kN",
                       invalidation_bits=np.array([False, True, False]))])
    mdf.save(tmp_path / "abs.mf4", overwrite=True)
    mdf.close()
    (tmp_path / "map.toml").write_text('[time]\ncolumn = "t_abs"\nunit = "ns"\n\n[[column]]\nname = "F"\n'
                                       'to = "/trolley/4/tie_rod"\nfield = "force_N"\n')
    rod = read_table(tmp_path / "abs.mf4", tmp_path / "map.toml").topic(tie_rod_topic(4))
    assert rod.t_ns.tolist() == t_ns.tolist()
    np.testing.assert_array_equal(rod["force_N"], [1e3, np.nan, 3e3])
    np.testing.assert_array_equal(rod["displacement_m"], [np.nan] * 3)


def test_progress_counts_the_work(csv_run, mdf_run):
    class Bar:
        def __init__(self, total, desc, unit):
            self.total, self.unit, self.done, self.closed = total, unit, 0, False
            bars.append(self)

        def update(self, n):
            self.done += n

        def close(self):
            self.closed = True

    bars = []
    read_table(csv_run[0], csv_run[1], start=SAMPLE_START_NS, progress=Bar)
    read_table(mdf_run[0], mdf_run[1], progress=Bar)
    (rows, channels) = bars
    assert rows.unit == "row" and rows.done == rows.total == 5000 and rows.closed
    assert channels.unit == "channel" and channels.done == channels.total == 52 and channels.closed   # 49 fast, 3 set point


# --- bad maps and inputs: one line naming the key, exit 2 ------------------------------------

def _run(capsys, path, map_text, tmp_path, *extra):
    map_path = tmp_path / "bad.toml"
    map_path.write_text(map_text)
    code = main(["import", str(path), "--map", str(map_path), "-o", str(tmp_path / "out.mcap"), *extra])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err
    assert not (tmp_path / "out.mcap").exists()
    return err


START = ("--start", "2026-12-11T00:00:00Z")


def test_a_column_pattern_that_matches_nothing(csv_run, tmp_path, capsys):
    err = _run(capsys, csv_run[0], CSV_MAP.replace('"Fz_T{i}_{side}"', '"Fz_T{i}_{side}_kN"'), tmp_path, *START)
    assert "column[14].name = 'Fz_T{i}_{side}_kN' matches no column of run.csv (its columns: t_ms, theta_deg" in err


def test_a_unit_that_is_not_of_the_field(csv_run, tmp_path, capsys):
    err = _run(capsys, csv_run[0], CSV_MAP.replace('unit = "kN*m"', 'unit = "kg"'), tmp_path, *START)
    assert "column[3].unit: 'kg' is [mass]" in err


def test_a_unit_that_contradicts_the_mdf4_channel(mdf_run, tmp_path, capsys):
    err = _run(capsys, mdf_run[0], MDF_MAP.replace('unit = "kN"', 'unit = "N"'), tmp_path)
    assert "column[12].unit = 'N', but channel 'Hub0.inner.Fz' of run.mf4 is in 'kN'" in err


def test_a_csv_without_its_time_column(csv_run, tmp_path, capsys):
    err = _run(capsys, csv_run[0], CSV_MAP.replace('column = "t_ms"', 'column = "time"'), tmp_path, *START)
    assert "[time].column = 'time' is not a column of run.csv (its columns: t_ms, theta_deg" in err


def test_a_relative_csv_without_a_start(csv_run, tmp_path, capsys):
    err = _run(capsys, csv_run[0], CSV_MAP, tmp_path)
    assert "run.csv: its times are relative (time column 't_ms' starts at 0 ms); give the run's start time (--start" \
        in err


def test_a_time_unit_that_is_no_time(csv_run, tmp_path, capsys):
    err = _run(capsys, csv_run[0], CSV_MAP.replace('unit = "ms"', 'unit = "mm"'), tmp_path, *START)
    assert "[time].unit: 'mm' is [length]" in err


def test_a_start_that_is_not_iso_8601(csv_run, tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["import", str(csv_run[0]), "--map", str(csv_run[1]), "--start", "yesterday"])
    err = capsys.readouterr().err.strip()
    assert exit_.value.code == 2 and len(err.splitlines()) == 1
    assert "argument --start: 'yesterday': expected an ISO 8601 time" in err


def test_text_in_a_number_column_and_times_going_back(tmp_path, capsys):
    cmap = '[time]\ncolumn = "t"\nunit = "s"\n[[column]]\nname = "F"\nto = "/trolley/1/tie_rod"\nfield = "force_N"\n'
    (tmp_path / "text.csv").write_text("t,F\n0,1.0\n1,broken\n")
    assert "text.csv: column 'F' (column[1]) row 2: 'broken'; expected a number" in _run(
        capsys, tmp_path / "text.csv", cmap, tmp_path, *START)
    (tmp_path / "back.csv").write_text("t,F\n0,1.0\n2,1.0\n1,1.0\n")
    assert "back.csv: time column 't': time goes back at row 3" in _run(
        capsys, tmp_path / "back.csv", cmap, tmp_path, *START)


def test_an_unknown_suffix(tmp_path, capsys):
    (tmp_path / "run.xlsx").write_bytes(b"PK")
    err = _run(capsys, tmp_path / "run.xlsx", CSV_MAP, tmp_path)
    assert "run.xlsx: unknown suffix '.xlsx'; expected a CSV (.csv) or MDF4 (.mf4, .mdf) file" in err
