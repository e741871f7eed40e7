"""An independent implementation reads aptlab's files: @mcap/core + @mcap/support
(TypeScript, from npm) count messages per topic, read metadata and attachments and
decode the protobuf blocks with protobufjs from the file's FileDescriptorSet."""

import json
import math
import shutil
import subprocess
from pathlib import Path

import pytest

from aptlab.logs import write_run
from aptlab.logs.sample import SAMPLE_START_NS, sample_runlog
from aptlab.runlog import hub_topic

SCRIPT = Path(__file__).parent / "node" / "count.mjs"
NPM = shutil.which("npm")
NODE = shutil.which("node")


@pytest.fixture(scope="module")
def node_dir(tmp_path_factory):
    if NPM is None or NODE is None:
        pytest.skip("npm/node not installed: the independent TypeScript reader cannot run")
    folder = tmp_path_factory.mktemp("npm")
    subprocess.run([NPM, "init", "-y"], cwd=folder, check=True, capture_output=True, timeout=120)
    out = subprocess.run([NPM, "install", "--no-audit", "--no-fund", "@mcap/core@2", "@mcap/support@1"],
                         cwd=folder, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    shutil.copy(SCRIPT, folder / "count.mjs")
    return folder


def run_node(folder: Path, path: Path) -> dict:
    out = subprocess.run([NODE, "count.mjs", str(path)], cwd=folder, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout)


LOG = sample_runlog(duration_s=1.2)


@pytest.mark.parametrize("layout, encoding, compression", [
    ("block", "protobuf", "zstd"), ("block", "protobuf", "lz4"), ("sample", "json", "none"),
    ("block", "json", "zstd")])
def test_typescript_reader_counts_topics_and_reads_metadata(node_dir, tmp_path, layout, encoding,
                                                           compression):
    block = 200
    path = write_run(tmp_path / "run.mcap", LOG, layout, encoding, compression, block_size=block,
                     chunk_size=64_000)
    got = run_node(node_dir, path)
    expected = {n: (math.ceil(len(t) / block) if layout == "block" else len(t))
                for n, t in LOG.topics.items()}
    assert got["counts"] == expected
    assert got["streamCounts"] == expected and got["streamDone"] is True
    assert int(got["messageCount"]) == sum(expected.values())
    assert got["metadata"] == [{"name": "aptlab.run", "metadata": LOG.metadata}]
    assert got["attachments"] == [{"name": "facility.toml", "size": len(LOG.attachments["facility.toml"])}]
    assert got["library"].startswith("aptlab")
    hub = got["first"][hub_topic(1, "left")]
    assert hub["log_time"] == str(SAMPLE_START_NS)
    fz = LOG.topics[hub_topic(1, "left")]["fz_N"]
    if encoding == "protobuf":
        assert hub["schema"] == "aptlab.v1.HubBlock"
        assert hub["decoded"]["t_ns"][0] == str(SAMPLE_START_NS)  # int64 exact through protobufjs
        assert hub["decoded"]["t_ns"][-1] == str(SAMPLE_START_NS + (block - 1) * 1_000_000)
        assert hub["decoded"]["fz_N"] == fz[:block].tolist()      # doubles bit-exact
    elif layout == "sample":
        assert hub["decoded"]["fz_N"] == fz[0]
    else:
        assert hub["decoded"]["fz_N"] == fz[:block].tolist()


def test_a_foreign_json_log_written_by_the_typescript_writer_reads_through_a_map(node_dir, tmp_path):
    """@mcap/core's McapWriter writes a DAQ's JSON log (its own topic names, Foxglove stamps);
    aptlab reads it through a channel map into the native values, to the last bit."""
    from aptlab.logs import read_run
    from aptlab.logs.channelmap import channel_map_from_toml
    from aptlab.runlog import SHAFT_STATE

    shutil.copy(SCRIPT.parent / "write_foreign.mjs", node_dir / "write_foreign.mjs")
    n = 300

    def stamp(t):
        return {"sec": t // 1_000_000_000, "nsec": t % 1_000_000_000}

    topics = {}
    shaft = LOG.topic(SHAFT_STATE)
    topics["/acme/shaft"] = {"t_ns": [str(t) for t in shaft.t_ns[:n].tolist()], "messages": [
        {"timestamp": stamp(t), "angle": a, "speed": w} for t, a, w in
        zip(shaft.t_ns[:n].tolist(), shaft["angle_rad"][:n].tolist(), shaft["speed_radps"][:n].tolist())]}
    for side, tag in (("left", "IN"), ("right", "OUT")):
        hub = LOG.topic(hub_topic(1, side))
        topics[f"/acme/t1/{tag}/force"] = {"t_ns": [str(t) for t in hub.t_ns[:n].tolist()], "messages": [
            {"timestamp": stamp(t), "force": {"x": x, "y": y, "z": z}} for t, x, y, z in
            zip(hub.t_ns[:n].tolist(), *(hub[f][:n].tolist() for f in ("fx_N", "fy_N", "fz_N")))]}
    (tmp_path / "in.json").write_text(json.dumps({"topics": topics}))
    out = subprocess.run([NODE, "write_foreign.mjs", str(tmp_path / "in.json"), str(tmp_path / "acme.mcap")],
                         cwd=node_dir, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    cmap = channel_map_from_toml(b"""
[sides]
IN = "left"
OUT = "right"

[[channel]]
topic = "/acme/shaft"
to = "/shaft/state"
time = "timestamp"
fields = { angle_rad = "angle", speed_radps = "speed" }

[[channel]]
topic = "/acme/t{i}/{side}/force"
to = "/trolley/{i}/hub/{side}"
time = "timestamp"
fields = { fx_N = "force.x", fy_N = "force.y", fz_N = "force.z" }
""", "acme.toml")
    log = read_run(tmp_path / "acme.mcap", channel_map=cmap)
    assert log.salvage.clean and "@mcap/core" in log.salvage.library
    got = log.topic(SHAFT_STATE)
    assert (got.t_ns == shaft.t_ns[:n]).all() and (got["angle_rad"] == shaft["angle_rad"][:n]).all()
    for side in ("left", "right"):
        got, want = log.topic(hub_topic(1, side)), LOG.topic(hub_topic(1, side))
        for f in ("fx_N", "fy_N", "fz_N"):
            assert (got[f] == want[f][:n]).all(), f
