"""The data-section layout: metadata and attachments lead it, right after the Header
(and, unchunked, the Schema and Channel records), before any message; the summary still
indexes them (MCAP spec: Metadata, Attachment, MetadataIndex, AttachmentIndex). Other
readers must read such files: the mcap library (indexed and streamed) and rerun's MCAP
reader (Rust, ``rerun mcap info``); the TypeScript reader is tests/test_logs_node.py."""

import io
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader

from aptlab.logs import write_run
from aptlab.logs.sample import sample_runlog

LOG = sample_runlog(duration_s=1.2)
LOG.attachments["scenario.toml"] = b'name = "rough_road_10kmh"\nseed = 7\n'
LOG.other_metadata["daq"] = {"operator": "night shift"}
RERUN = shutil.which("rerun", path=str(Path(sys.executable).parent))

VARIANTS = [dict(compression="zstd"), dict(compression="lz4"), dict(compression="none"),
            dict(chunked=False), dict(summary=False)]


@pytest.fixture(scope="module", params=VARIANTS, ids=lambda v: "-".join(f"{k}={x}" for k, x in v.items()))
def written(request, tmp_path_factory):
    path = tmp_path_factory.mktemp("layout") / "run.mcap"
    write_run(path, LOG, chunk_size=64_000, **request.param)
    return request.param, path


def test_metadata_and_attachments_precede_every_message(written):
    variant, path = written
    with open(path, "rb") as f:
        kinds = [type(r).__name__ for r in StreamReader(f, validate_crcs=True).records]
    first_message = kinds.index("Message")
    assert kinds[0] == "Header"
    lead = [k for k in kinds[1:first_message] if k not in ("Schema", "Channel")]
    assert lead == ["Metadata", "Metadata", "Attachment", "Attachment"], kinds[:first_message]
    assert "Metadata" not in kinds[first_message:] and "Attachment" not in kinds[first_message:]


def test_the_mcap_library_reads_them_through_the_summary_indexes(written):
    variant, path = written
    data = path.read_bytes()
    reader = make_reader(io.BytesIO(data), validate_crcs=True)
    summary = reader.get_summary()
    if variant.get("summary") is False:
        assert summary is None
    else:
        names = {i.name: i.offset for i in summary.attachment_indexes}
        assert set(names) == set(LOG.attachments)
        first_message = min(c.chunk_start_offset for c in summary.chunk_indexes) if summary.chunk_indexes \
            else len(data)
        assert all(offset < first_message for offset in names.values())
        assert {i.name for i in summary.metadata_indexes} == {"aptlab.run", "daq"}
        assert all(i.offset < first_message for i in summary.metadata_indexes)
        assert {a.name: a.data for a in reader.iter_attachments()} == LOG.attachments
        assert {m.name: m.metadata for m in reader.iter_metadata()} == {"aptlab.run": LOG.metadata,
                                                                     "daq": LOG.other_metadata["daq"]}
    blocks = sum(-(-len(t) // 500) for t in LOG.topics.values())
    assert sum(1 for _ in reader.iter_messages()) == blocks


@pytest.mark.skipif(RERUN is None, reason="rerun CLI (rerun-sdk) not installed in the venv")
def test_rerun_mcap_info_reads_them(written):
    variant, path = written
    if variant.get("summary") is False:
        pytest.skip("rerun mcap info needs the summary section")
    out = subprocess.run([RERUN, "mcap", "info", str(path)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    fields = dict(line.split(None, 1) for line in out.stdout.splitlines()[:14]
                  if line.startswith("  ") and len(line.split(None, 1)) == 2)
    assert fields["Attachments"].strip() == "2" and fields["Metadata"].strip() == "2", out.stdout
    blocks = sum(-(-len(t) // 500) for t in LOG.topics.values())
    assert fields["Messages"].strip() == str(blocks), out.stdout
