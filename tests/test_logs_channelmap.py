"""Channel maps: foreign logs (ROS 2 CDR, a vendor's protobuf, JSON) read into the log format."""

import json
from pathlib import Path

import numpy as np
import pytest

from aptlab.cli import main
from aptlab.cli.inspect import EXIT_CLEAN, EXIT_UNREADABLE
from aptlab.errors import ConfigError
from aptlab.logs import read_run
from aptlab.logs.channelmap import channel_map_from_toml, load_channel_map
from aptlab.runlog import is_truth_topic

from foreign_logs import ROS2_MAP, write_protobuf, write_ros2

SAMPLE = Path(__file__).resolve().parents[1] / "data" / "sample_run.mcap"


@pytest.fixture(scope="module")
def native():
    return read_run(SAMPLE)


@pytest.fixture(scope="module")
def ros2(native, tmp_path_factory):
    folder = tmp_path_factory.mktemp("ros2")
    (folder / "map.toml").write_text(write_ros2(native, folder / "run.mcap"))
    return folder / "run.mcap", folder / "map.toml"


def _assert_same_daq_topics(native, log, rel=1e-12):
    daq = {n: t for n, t in native.topics.items() if not is_truth_topic(n)}
    assert set(log.topics) == set(daq)
    for name, top in daq.items():
        got = log.topics[name]
        assert np.array_equal(got.t_ns, top.t_ns), name
        assert list(got.fields) == list(top.fields), name
        for f, v in top.fields.items():
            np.testing.assert_allclose(got.fields[f], v, rtol=rel, atol=0.0, err_msg=f"{name} {f}")


def test_ros2_log_reads_through_its_map_as_the_native_log(native, ros2):
    path, map_path = ros2
    log = read_run(path, channel_map=load_channel_map(map_path))
    _assert_same_daq_topics(native, log)
    assert log.salvage.clean and not log.skipped_topics
    # two channels joined into one topic, one channel split into eight
    assert log.mapped_topics["/daq/trolley1/wheel_L/accel"] == ["/trolley/1/hub/left"]
    assert len(log.mapped_topics["/daq/suspension"]) == 8
    assert log.channel_map["channel_map_name"] == "ros2-daq" and len(log.channel_map["channel_map_sha256"]) == 64


def test_vendor_protobuf_in_kN_degrees_rpm_and_microseconds(native, tmp_path):
    path = tmp_path / "vendor.mcap"
    text = write_protobuf(native, path)
    log = read_run(path, channel_map=channel_map_from_toml(text.encode(), "vendor.toml"))
    _assert_same_daq_topics(native, log, rel=1e-14)


def test_json_channels_with_a_foxglove_time_stamp(tmp_path):
    from mcap.writer import Writer

    path = tmp_path / "json.mcap"
    t0 = 1_796_947_200_000_000_000
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("daq.Tie", "jsonschema", b'{"type": "object"}')
        cid = w.register_channel("/daq/tie/2", "json", sid)
        for k in range(10):
            msg = {"timestamp": {"sec": t0 // 10**9, "nsec": k * 1_000_000}, "x": 0.5 * k, "F": {"kN": 2.0}}
            w.add_message(cid, log_time=t0 + 5, data=json.dumps(msg).encode(), publish_time=t0)
        w.finish()
    cmap = channel_map_from_toml(b"""
[[channel]]
topic = "/daq/tie/{i}"
to = "/trolley/{i}/tie_rod"
time = "timestamp"
fields = { displacement_m = { path = "x", unit = "mm" }, force_N = { path = "F.kN", unit = "kN", gain = 1.5, offset = 0.1 } }
""", "json.toml")
    top = read_run(path, channel_map=cmap).topic("/trolley/2/tie_rod")
    np.testing.assert_array_equal(top.t_ns, t0 + np.arange(10) * 1_000_000)
    np.testing.assert_allclose(top["displacement_m"], 0.5e-3 * np.arange(10), rtol=1e-15)
    np.testing.assert_allclose(top["force_N"], (1.5 * 2.0 + 0.1) * 1e3, rtol=1e-15)


def _map_with(old: str, new: str) -> bytes:
    assert old in ROS2_MAP
    return ROS2_MAP.replace(old, new, 1).encode()


@pytest.mark.parametrize("old, new, key", [
    ('unit = "mm"', 'unit = "kg"', "channel[6].fields.displacement_m.unit"),
    ('unit = "mm"', 'unit = "furlongs per fortnight squared"', "channel[6].fields.displacement_m.unit"),
    ('topic = "/daq/trolley{i}/wheel_{side}/wrench"', 'topic = "/daq/trolley{n}/wheel_{side}/wrench"',
     "channel[1].topic"),
    ('to = "/trolley/{i}/hub/{side}"', 'to = "/trolley/{i}/hubs/{side}"', "channel[1].to"),
    ('fx_N = "wrench.force.x"', 'fq_N = "wrench.force.x"', "channel[1].fields"),
    ('fx_N = "wrench.force.x"', 'fx_N = "wrench..force"', "channel[1].fields.fx_N.path"),
    ('L = "left"', 'L = "inner"', "[sides] L"),
])
def test_a_bad_map_is_one_line_naming_the_key(old, new, key):
    with pytest.raises(ConfigError) as exc:
        channel_map_from_toml(_map_with(old, new), "m.toml")
    assert key in str(exc.value) and str(exc.value).startswith("m.toml: ") and "\n" not in str(exc.value)


def test_a_field_path_the_messages_lack_names_its_key_and_what_they_have(ros2, tmp_path, capsys):
    path, _ = ros2
    bad = tmp_path / "bad.toml"
    bad.write_bytes(_map_with('fz_N = "wrench.force.z"', 'fz_N = "wrench.force.zz"'))
    assert main(["inspect", str(path), "--map", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "channel[1].fields.fz_N" in err and "wrench.force.z" in err


def test_inspect_with_and_without_the_map(ros2, capsys):
    path, map_path = ros2
    assert main(["inspect", str(path), "--json"]) == EXIT_UNREADABLE   # no sample of the log format
    out, err = capsys.readouterr()
    rep = json.loads(out)
    assert not rep["topics"] and all("foreign topic" in why for why in rep["skipped_topics"].values())
    assert "--map" in err and err.count("\n") == 1
    assert main(["inspect", str(path), "--map", str(map_path)]) == EXIT_CLEAN
    out = capsys.readouterr().out
    assert "mapped /daq/suspension -> /trolley/1/suspension/left" in out
    assert "/trolley/3/hub/right" in out


def test_a_map_that_feeds_one_field_from_two_channels_reads_the_first_and_names_the_second(ros2):
    path, _ = ros2
    text = ROS2_MAP + '\n[[channel]]\ntopic = "/daq/trolley{i}/tie_rod"\nto = "/trolley/{i}/suspension/left"\n' \
        'fields = { stroke_m = "data[0]" }\n[[channel]]\ntopic = "/daq/suspension"\nto = "/trolley/1/suspension/left"\n' \
        'fields = { stroke_m = "data[0]" }\n'
    log = read_run(path, channel_map=channel_map_from_toml(text.encode(), "m.toml"))
    reasons = " ".join(log.skipped_topics.values())
    assert "feeds already" in reasons


def test_the_example_map_in_pipelines_reads_the_ros2_log(native, ros2):
    example = Path(__file__).resolve().parents[1] / "pipelines" / "ros2-channel-map.toml"
    _assert_same_daq_topics(native, read_run(ros2[0], channel_map=load_channel_map(example)))


def test_ros1_wrench_stamped_with_its_genpy_time_stamp(native, tmp_path):
    from mcap_ros1._vendor.genpy.dynamic import generate_dynamic
    from mcap_ros1.writer import Writer

    text = ("Header header\ngeometry_msgs/Wrench wrench\n" + "=" * 80 + "\nMSG: std_msgs/Header\n"
            "uint32 seq\ntime stamp\nstring frame_id\n" + "=" * 80 + "\nMSG: geometry_msgs/Wrench\n"
            "geometry_msgs/Vector3 force\ngeometry_msgs/Vector3 torque\n" + "=" * 80
            + "\nMSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n")
    classes = generate_dynamic("geometry_msgs/WrenchStamped", text)
    WrenchStamped, Vector3 = classes["geometry_msgs/WrenchStamped"], classes["geometry_msgs/Vector3"]
    hub = native.topic("/trolley/3/hub/right")
    path = tmp_path / "ros1.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        for k, t in enumerate(hub.t_ns[:200].tolist()):
            m = WrenchStamped()
            m.header.stamp.secs, m.header.stamp.nsecs = divmod(t, 1_000_000_000)
            m.wrench.force = Vector3(*(float(hub.fields[a][k]) for a in ("fx_N", "fy_N", "fz_N")))
            w.write_message("/rig/t3/right", m, log_time=t + 7, publish_time=t)
        w.finish()
    cmap = channel_map_from_toml(b'[[channel]]\ntopic = "/rig/t{i}/{side}"\nto = "/trolley/{i}/hub/{side}"\n'
                                 b'time = "header.stamp"\n'
                                 b'fields = { fz_N = "wrench.force.z", fy_N = "wrench.force.y" }\n', "ros1.toml")
    got = read_run(path, channel_map=cmap).topic("/trolley/3/hub/right")
    np.testing.assert_array_equal(got.t_ns, hub.t_ns[:200])
    np.testing.assert_array_equal(got["fz_N"], hub["fz_N"][:200])
    assert list(got.fields) == ["fy_N", "fz_N"]                 # in the log format's order


@pytest.mark.parametrize("time, offset_ns", [("log", 250), ("publish", 0)])
def test_the_records_log_or_publish_time(tmp_path, time, offset_ns):
    from mcap.writer import Writer

    path = tmp_path / "times.mcap"
    t0 = 1_796_947_200_000_000_000
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        cid = w.register_channel("/daq/stroke_FL", "json", 0)
        for k in range(50):                 # the DAQ logs each sample 250 ns after it published it
            w.add_message(cid, log_time=t0 + k * 1_000_000 + 250, publish_time=t0 + k * 1_000_000,
                          data=json.dumps({"s": 1e-3 * k}).encode())
        w.finish()
    cmap = channel_map_from_toml(f'[[channel]]\ntopic = "/daq/stroke_FL"\nto = "/trolley/2/suspension/left"\n'
                                 f'time = "{time}"\nfields = {{ stroke_m = "s" }}\n'.encode(), "t.toml")
    top = read_run(path, channel_map=cmap).topic("/trolley/2/suspension/left")
    np.testing.assert_array_equal(top.t_ns, t0 + np.arange(50) * 1_000_000 + offset_ns)
