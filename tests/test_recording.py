"""The Rerun recording, read back from the written .rrd and checked against its input."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pytest
from rerun.chunk import RrdReader

from aptlab.logs.reader import read_run
from aptlab.recording import DamageTimeline, RecordingOptions, envelope, merge_rows, write_recording
from aptlab.runlog import SHAFT_STATE, RunLog, Topic, estimate_topic, hub_topic, truth_contact_topic

SAMPLE = Path(__file__).resolve().parents[1] / "data" / "sample_run.mcap"
RERUN = Path(sys.executable).with_name("rerun")


def read_series(path, entity):
    """Times [ns] and (rows, values) of one entity's temporal Scalars."""
    ts, vs = [], []
    for chunk in RrdReader(str(path)).stream().filter(content=entity, is_static=False).to_chunks():
        rb = chunk.to_record_batch()
        name = next((c for c in rb.schema.names if c.endswith("Scalars:scalars")), None)
        if name is None:
            continue
        ts.append(rb.column("time").cast(pa.int64()).to_numpy())
        vs.append(np.asarray(pc.list_flatten(rb.column(name))).reshape(len(rb), -1))
    t, v = np.concatenate(ts), np.concatenate(vs)
    order = np.argsort(t, kind="stable")
    return t[order], v[order]


@pytest.fixture(scope="module")
def run():
    return read_run(SAMPLE)


@pytest.fixture(scope="module")
def recording(run, tmp_path_factory):
    """A recording with measured, modelled and estimated signals and a damage timeline."""
    modelled = RunLog(facility=run.facility)
    estimated = RunLog(facility=run.facility)
    for i in (1, 2, 3, 4):
        for side in ("left", "right"):
            truth = run.topic(truth_contact_topic(i, side))
            modelled.add(Topic(truth.name, truth.t_ns, {k: v * 0.97 for k, v in truth.fields.items()}))
            fields = dict(truth.fields)
            fields.update({f"{k}_sigma": np.full(len(truth), 800.0) for k in truth.fields})
            estimated.add(Topic(estimate_topic(i, side), truth.t_ns, fields))
    t0, t1 = run.span_ns
    k = 5
    esal = np.cumsum(np.ones((k, 360)), axis=0)
    damage = DamageTimeline(np.linspace(t0, t1, k).astype(np.int64), esal, 2 * esal,
                            np.arange(1.0, 200.0), np.ones(199))
    window = (t0 + 1_000_000_000, t0 + 1_500_000_000)
    path = tmp_path_factory.mktemp("rrd") / "sample.rrd"
    opts = RecordingOptions(envelope_rate_hz=20.0, full_rate_windows_ns=[window])
    info = write_recording(path, run.facility, run, modelled, estimated, damage, opts)
    return info, window, opts


def test_rrd_verify_accepts_the_file(recording):
    info, _, _ = recording
    res = subprocess.run([str(RERUN), "rrd", "verify", str(info.path)], capture_output=True,
                         text=True, timeout=120, env={**os.environ, "RERUN_ANALYTICS": "0"})
    assert res.returncode == 0, res.stderr
    assert info.size_bytes == info.path.stat().st_size > 100_000


def series_names(path, entity):
    """The line names of an entity's static SeriesLines."""
    for chunk in RrdReader(str(path)).stream().filter(content=entity, is_static=True).to_chunks():
        rb = chunk.to_record_batch()
        name = next((c for c in rb.schema.names if c.endswith("SeriesLines:names")), None)
        if name is not None:
            return [str(x) for x in pc.list_flatten(rb.column(name)).to_pylist()]
    return []


def test_entities_and_the_embedded_blueprint(recording):
    info, _, _ = recording
    reader = RrdReader(str(info.path))
    assert len(reader.recordings()) == 1 and len(reader.blueprints()) == 1
    entities = set(info.entities)
    for i in (1, 2, 3, 4):
        for side in ("left", "right"):
            names = series_names(info.path, f"/signals/trolley{i}/{side}/fz_N")
            for src in ("modelled", "estimated", "truth"):
                assert f"{side} {src} max" in names
            assert "+2 sigma" in names
            assert (f"{side} measured min" in names) == (i in (1, 3))    # hubs on 1 and 3 only
    for e in ("/rig/hub", "/rig/track/esal", "/damage/esal_inner", "/signals/shaft/torque_Nm",
              "/signals/setpoint/speed_mps", "/rig/hub/arm3/trolley/loads"):
        assert e in entities


def test_envelope_rows_and_values_match_the_input(run, recording):
    """The measured series is the hub's load carried to the contact patch, enveloped."""
    from aptlab.hubload import contact_from_hub

    info, window, opts = recording
    hub = contact_from_hub(run.topic(hub_topic(1, "left")), run.facility, "left", run.topic(SHAFT_STATE))
    t, v = read_series(info.path, "/signals/trolley1/left/fz_N")
    names = series_names(info.path, "/signals/trolley1/left/fz_N")
    cols = [names.index("left measured min"), names.index("left measured max")]
    have = ~np.isnan(v[:, cols[0]])
    t_ref, mm_ref = envelope(hub.t_ns, hub.fields["fz_N"], int(1e9 / opts.envelope_rate_hz),
                             [window], origin_ns=run.span_ns[0])
    np.testing.assert_array_equal(t[have], t_ref)
    np.testing.assert_array_equal(v[have][:, cols], mm_ref)
    assert info.rows["/signals/trolley1/left/fz_N"] == len(t)
    # the peaks survive the envelope
    assert np.nanmax(v[:, cols[1]]) == hub.fields["fz_N"].max()
    assert np.nanmin(v[:, cols[0]]) == hub.fields["fz_N"].min()
    # inside the full-rate window every sample is a row of its own
    inside = (hub.t_ns >= window[0]) & (hub.t_ns < window[1])
    assert set(hub.t_ns[inside]) <= set(t[have])
    row = {tt: k for k, tt in enumerate(t)}
    np.testing.assert_array_equal(v[[row[x] for x in hub.t_ns[inside]], cols[0]], hub.fields["fz_N"][inside])


def test_rig_transform_follows_the_shaft_angle(run, recording):
    info, _, _ = recording
    rows = []
    for chunk in RrdReader(str(info.path)).stream().filter(content="/rig/hub", is_static=False).to_chunks():
        rb = chunk.to_record_batch()
        name = next(c for c in rb.schema.names if c.endswith("quaternion"))
        t = rb.column("time").cast(pa.int64()).to_numpy()
        q = np.asarray(pc.list_flatten(pc.list_flatten(rb.column(name)))).reshape(len(rb), 4)
        rows.append((t, q))
    t = np.concatenate([r[0] for r in rows])
    q = np.concatenate([r[1] for r in rows])
    shaft = run.topic("/shaft/state")
    theta = np.interp(t, shaft.t_ns, shaft.fields["angle_rad"])
    np.testing.assert_allclose(2 * np.arctan2(q[:, 2], q[:, 3]), np.angle(np.exp(1j * theta)),
                               atol=1e-6)


def test_envelope_is_nan_aware_and_keeps_extremes():
    t = np.arange(10, dtype=np.int64) * 100
    v = np.array([1.0, np.nan, 5.0, -2.0, np.nan, np.nan, 3.0, 9.0, 0.0, 1.0])
    tb, mm = envelope(t, v, 300)
    np.testing.assert_array_equal(tb, [0, 300, 600, 900])
    np.testing.assert_array_equal(mm, [[1, 5], [-2, -2], [0, 9], [1, 1]])
    tb, mm = envelope(t, v, 300, full_windows=[(300, 500)])     # widened to the bin [300, 600)
    np.testing.assert_array_equal(tb, [0, 300, 400, 500, 600, 900])
    tb, mm = envelope(t + 50, v, 300, origin_ns=0)               # bins from the run's origin
    np.testing.assert_array_equal(tb, [0, 300, 600, 900])


def test_merged_rows_keep_every_source():
    a = (np.array([0, 10, 20]), np.array([[1.0, 2.0], [3, 4], [5, 6]]))
    b = (np.array([10, 30]), np.array([[7.0], [8.0]]))
    t, v = merge_rows([a, b])
    np.testing.assert_array_equal(t, [0, 10, 20, 30])
    np.testing.assert_array_equal(v[:, 2], [np.nan, 7.0, np.nan, 8.0])
    np.testing.assert_array_equal(v[1], [3, 4, 7])


def viewer_screenshot(rrd: Path, png: Path, timeout_s: float = 180.0) -> None:
    """Open ``rrd`` in the real Rerun viewer, headless on 127.0.0.1, and save a screenshot
    once two consecutive frames are equal (chunks load lazily)."""
    import hashlib
    import socket
    import time

    import rerun_cli
    from rerun.experimental import ViewerClient

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    exe = Path(rerun_cli.__file__).with_name("rerun")          # the binary, not the shim
    proc = subprocess.Popen([str(exe), "--headless", "--bind", "127.0.0.1", "--port", str(port),
                             "--hide-welcome-screen", "--memory-limit", "2GB", "--window-size", "1600x900"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env={**os.environ, "RERUN_ANALYTICS": "0"})
    t0 = time.monotonic()
    try:
        viewer = None
        while viewer is None and time.monotonic() - t0 < 30:
            try:
                viewer = ViewerClient.connect(f"rerun+http://127.0.0.1:{port}/proxy")
                viewer.get_state()
            except Exception:            # not listening yet
                viewer = None
                time.sleep(0.2)
        assert viewer is not None, "the headless viewer did not start"
        viewer.open(str(rrd.resolve()))
        previous = None
        while time.monotonic() - t0 < timeout_s:
            time.sleep(1.0)
            image = viewer.take_screenshot()
            digest = hashlib.sha256(image).hexdigest()
            if digest == previous:
                break
            previous = digest
        png.write_bytes(image)
    finally:
        proc.terminate()
        proc.wait(10)


@pytest.mark.skipif(not Path("/usr/share/vulkan/icd.d").is_dir(),
                    reason="no Vulkan driver: apt-get install mesa-vulkan-drivers (.ci/run does)")
def test_the_real_viewer_shows_the_recording(recording, tmp_path):
    from PIL import Image
    info, _, _ = recording
    png = tmp_path / "shot.png"
    viewer_screenshot(info.path, png)
    img = np.asarray(Image.open(png).convert("RGB"), dtype=float)
    assert img.shape[0] > 500 and img.shape[1] > 800
    # not blank: many distinct colours, and the 3D view (left half) holds the coloured rig
    left = img[80:-60, : img.shape[1] // 2]
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 2000
    saturated = (left.max(axis=2) - left.min(axis=2)) > 80
    assert saturated.mean() > 0.01
