"""aptlab map --init: a draft channel map of a foreign MCAP file, loadable as it is."""

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest

from aptlab.cli import main
from aptlab.logs import read_run
from aptlab.logs.channelmap import channel_map_from_toml, load_channel_map
from aptlab.logs.draftmap import draft_map
from aptlab.runlog import SETPOINT, SHAFT_STATE, topic_kind

from foreign_logs import write_protobuf, write_ros2

SAMPLE = Path(__file__).resolve().parents[1] / "data" / "sample_run.mcap"
T0 = 1_796_947_200_000_000_000


@pytest.fixture(scope="module")
def native():
    return read_run(SAMPLE)


@pytest.fixture(scope="module")
def ros2(native, tmp_path_factory):
    path = tmp_path_factory.mktemp("ros2") / "run.mcap"
    write_ros2(native, path)
    return path


@pytest.fixture(scope="module")
def vendor(native, tmp_path_factory):
    path = tmp_path_factory.mktemp("vendor") / "vendor.mcap"
    write_protobuf(native, path)
    return path


def _channel(data: dict, topic: str) -> dict:
    found = [c for c in data.get("channel", []) if c["topic"] == topic]
    assert len(found) == 1, [c["topic"] for c in data.get("channel", [])]
    return found[0]


def _assert_same(native, log, names, rel=0.0, fields=None):
    for name in names:
        want, got = native.topic(name), log.topic(name)
        assert np.array_equal(got.t_ns, want.t_ns), name
        assert list(got.fields) == list(fields or want.fields), name
        for f in got.fields:
            np.testing.assert_allclose(got.fields[f], want.fields[f], rtol=rel, atol=0.0, err_msg=f"{name} {f}")


def test_the_ros2_draft_loads_as_it_is_and_reads_the_hubs_as_the_native_log(native, ros2, tmp_path):
    text = draft_map(ros2)
    (tmp_path / "draft.toml").write_text(text)
    cmap = load_channel_map(tmp_path / "draft.toml")
    data = tomllib.loads(text)
    assert data["sides"] == {"L": "left", "R": "right"} and "trolleys" not in data
    wrench = _channel(data, "/daq/trolley{i}/wheel_{side}/wrench")    # four channels, one entry
    assert wrench["to"] == "/trolley/{i}/hub/{side}" and wrench["time"] == "header.stamp"
    assert wrench["fields"] == {"fx_N": "wrench.force.x", "fy_N": "wrench.force.y", "fz_N": "wrench.force.z",
                                "mx_Nm": "wrench.torque.x", "my_Nm": "wrench.torque.y", "mz_Nm": "wrench.torque.z"}
    assert "# /daq/trolley{i}/wheel_{side}/wrench: 4 channels (i: 1, 3; side: L, R)" in text
    assert _channel(data, "/daq/shaft/joint_states")["fields"] == {
        "angle_rad": "position[0]", "speed_radps": "velocity[0]", "torque_Nm": "effort[0]"}
    # what names do not say stays a comment, with the paths to choose from
    assert '# topic = "/daq/trolley{i}/tie_rod"' in text and '# to = "/trolley/{i}/tie_rod"' in text
    assert "data[0] .. data[7]" in text and '# topic = "/daq/suspension"' in text
    log = read_run(ros2, channel_map=cmap)
    hubs = [n for n in native.topics if topic_kind(n) == "hub"]
    assert len(hubs) == 4
    _assert_same(native, log, hubs)
    assert np.array_equal(log.topic(SHAFT_STATE)["angle_rad"], native.topic(SHAFT_STATE)["angle_rad"])
    assert "/daq/trolley2/tie_rod" in log.skipped_topics


def test_the_vendor_draft_lists_its_paths_and_units_by_suffix(native, vendor):
    text = draft_map(vendor)
    data = tomllib.loads(text)
    assert data["sides"] == {"inner": "left", "outer": "right"}
    assert data["trolleys"] == {"0": 1, "1": 2, "2": 3, "3": 4}
    for path in ("force.Fx", "force.Fz", "moment.Mz", "acc_z", "speed_rpm", "angle_deg"):
        assert path in text
    shaft = _channel(data, "vendor/shaft")
    assert shaft["time"] == "t_us" and shaft["time_unit"] == "us"
    assert shaft["fields"]["angle_rad"] == {"path": "angle_deg", "unit": "deg"}
    assert shaft["fields"]["speed_radps"] == {"path": "speed_rpm", "unit": "rpm"}
    assert _channel(data, "vendor/setpoint")["fields"]["load_N"] == {"path": "load_kN", "unit": "kN"}
    assert _channel(data, "vendor/t{i}/tie_rod")["fields"] == {
        "displacement_m": {"path": "x_mm", "unit": "mm"}, "force_N": {"path": "f_kN", "unit": "kN"}}
    hub = _channel(data, "vendor/t{i}/{side}/hub")
    assert hub["fields"]["fz_N"] == "force.Fz"
    assert 'fz_N = "force.Fz"  # force z; no unit in its name: taken as N, check' in text
    log = read_run(vendor, channel_map=channel_map_from_toml(text.encode(), "draft.toml"))
    _assert_same(native, log, [SETPOINT, "/trolley/4/tie_rod", "/trolley/2/suspension/right"], rel=1e-14)
    _assert_same(native, log, [SHAFT_STATE], rel=1e-14, fields=["angle_rad", "speed_radps", "torque_Nm"])


def _write_json(path: Path) -> None:
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        hubs = {(i, s): w.register_channel(f"/rig/cart{i}/{s}/hub", "json", 0) for i in (1, 2) for s in ("FL", "FR")}
        info = w.register_channel("/rig/camera/info", "json", 0)
        w.register_channel("/rig/status", "json", 0)
        clock = w.register_channel("/rig/clock", "json", 0)
        for k in range(5):
            t = T0 + k * 1_000_000
            for (i, s), cid in hubs.items():
                msg = {"stamp_ms": t // 1_000_000, "fz_kN": 50.0 + k + i, "fy_kN": 0.5 * k}
                w.add_message(cid, log_time=t + 300, publish_time=t, data=json.dumps(msg).encode())
            w.add_message(info, log_time=t, publish_time=t, data=b'{"label": "front"}')
            w.add_message(clock, log_time=t, publish_time=t,
                          data=json.dumps({"timestamp": t / 1e9, "drift": 0.0}).encode())
        w.finish()


def test_json_channels_per_wheel_a_stamp_in_ms_and_channels_with_nothing_to_map(tmp_path):
    path = tmp_path / "rig.mcap"
    _write_json(path)
    text = draft_map(path)
    data = tomllib.loads(text)
    assert data["sides"] == {"FL": "left", "FR": "right"}
    hub = _channel(data, "/rig/cart{i}/{side}/hub")
    assert hub["to"] == "/trolley/{i}/hub/{side}" and hub["time"] == "stamp_ms" and hub["time_unit"] == "ms"
    assert hub["fields"] == {"fy_N": {"path": "fy_kN", "unit": "kN"}, "fz_N": {"path": "fz_kN", "unit": "kN"}}
    assert "# /rig/camera/info: json, no schema\n# no numeric field: nothing to map" in text
    assert "# /rig/status: json, no schema\n# not read: no message in the file" in text
    assert '# time = "timestamp"  # a time stamp in s' in text      # by its magnitude: epoch seconds
    top = read_run(path, channel_map=channel_map_from_toml(text.encode(), "d.toml")).topic("/trolley/2/hub/right")
    np.testing.assert_array_equal(top.t_ns, T0 + np.arange(5) * 1_000_000)
    np.testing.assert_array_equal(top["fz_N"], (52.0 + np.arange(5)) * 1e3)


def test_the_cli_writes_the_draft_and_refuses_to_overwrite_it(ros2, tmp_path, capsys):
    out = tmp_path / "map.toml"
    assert main(["map", "--init", str(ros2), "-o", str(out)]) == 0
    assert f"aptlab inspect {ros2} --map {out}" in capsys.readouterr().out
    assert load_channel_map(out).rules
    out.write_text("# edited\n")
    assert main(["map", "--init", str(ros2), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(out) in err and "--force" in err
    assert out.read_text() == "# edited\n"
    assert main(["map", "--init", str(ros2), "-o", str(out), "--force"]) == 0
    assert out.read_text() == draft_map(ros2)
    capsys.readouterr()
    assert main(["map", "--init", str(ros2)]) == 0
    assert capsys.readouterr().out == draft_map(ros2)


@pytest.mark.parametrize("make, says", [
    (lambda p: p.write_text("time,fz\n0,1\n"), "not an MCAP file"),
    (lambda p: p.write_bytes(SAMPLE.read_bytes()), "no foreign channel"),
    (lambda p: None, "no such file"),
])
def test_the_cli_errors_in_one_line(make, says, tmp_path, capsys):
    path = tmp_path / "run.mcap"
    make(path)
    assert main(["map", "--init", str(path)]) == 2
    out, err = capsys.readouterr()
    assert not out and err.count("\n") == 1 and err.startswith(f"aptlab map: error: {path}") and says in err
