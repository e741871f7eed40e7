"""The results store: catalog, atomic tables, idempotency, locking, recovery."""

import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pandas as pd
import pytest

from aptlab.errors import InputError
from aptlab.store import Store, StoreBusyError, StoreError, content_hash


def tables(k):
    return {"passes": pd.DataFrame({"station": [1, 2, 3], "esal": [0.1 * k, 0.2 * k, 0.3 * k]})}


def process(store, sha, run_id="run-1", date="2026-12-12", losses=False):
    store.begin_run(sha, run_id, "reference", date, f"/in/{run_id}.mcap", 123)
    return store.finish_run(sha, tables(1), losses=losses, timings_s={"total": 1.0})


def test_done_runs_are_readable_as_one_partitioned_dataset(tmp_path):
    with Store.open(tmp_path / "s") as st, st.write_lock():
        process(st, "a" * 64, "run-1")
        rec = process(st, "b" * 64, "run-2", losses=True)
        assert rec.status == "done_with_losses"
        df = st.read_table("passes")
    assert len(df) == 6 and set(df.run) == {"run-1-aaaaaaaaaaaa", "run-2-bbbbbbbbbbbb"}
    # Hive partitions, readable by pyarrow's dataset reader as one table
    import pyarrow.dataset as ds
    dataset = ds.dataset(tmp_path / "s" / "runs", format="parquet", partitioning="hive")
    assert dataset.to_table().num_rows == 6
    assert set(dataset.to_table().column("facility").to_pylist()) == {"reference"}


def test_content_hash_not_name(tmp_path):
    a = tmp_path / "a.mcap"
    a.write_bytes(b"x" * 5000)
    b = tmp_path / "renamed.mcap"
    shutil.copy(a, b)
    assert content_hash(a) == content_hash(b)
    (tmp_path / "c.mcap").write_bytes(b"x" * 4999 + b"y")
    assert content_hash(tmp_path / "c.mcap") != content_hash(a)


def test_unsafe_run_id_stays_inside_the_store(tmp_path):
    root = tmp_path / "s"
    with Store.open(root) as st, st.write_lock():
        process(st, "c" * 64, "../../etc/x")
    written = [p for p in tmp_path.rglob("*") if p.is_file()]
    assert all(root in p.parents for p in written)
    assert not (tmp_path / "etc").exists()


def test_a_killed_writer_leaves_nothing_counted(tmp_path):
    root = tmp_path / "s"
    with Store.open(root) as st, st.write_lock():
        process(st, "a" * 64, "run-1")
        st.begin_run("d" * 64, "run-9", "reference", "2026-12-12", "/in/9.mcap", 1)
        (root / ".staging" / ("d" * 64)).mkdir(parents=True)            # half-written tables
        orphan = root / "runs/facility=reference/date=2026-12-12/run=run-9-dddddddddddd"
        orphan.mkdir(parents=True)                                       # moved, not committed
        (orphan / "passes.parquet").write_bytes(b"partial")
    with Store.open(root) as st:
        assert {r.status for r in st.runs()} == {"done", "running"}
        with st.write_lock():                                            # recovery on lock
            assert [r.run_id for r in st.runs()] == ["run-1"]
            assert not orphan.exists() and not (root / ".staging").exists()
            assert len(st.read_table("passes")) == 3


def test_a_second_writer_is_told_the_store_is_busy(tmp_path):
    root = tmp_path / "s"
    Store.open(root).close()
    holder = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import sys, time
        from aptlab.store import Store
        st = Store.open({str(root)!r})
        with st.write_lock():
            print("locked", flush=True)
            sys.stdin.readline()
        """)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        with Store.open(root) as st:
            with pytest.raises(StoreBusyError, match=r"being written by pid \d+"):
                with st.write_lock(wait_s=0.5):
                    pass
    finally:
        holder.stdin.write("\n")
        holder.stdin.flush()
        holder.wait(10)
    with Store.open(root) as st, st.write_lock(wait_s=1.0):   # released when the holder ended
        pass


@pytest.fixture
def small_disk(tmp_path):
    """A 2 MB tmpfs: a real file system that fills up (needs root, as CI has)."""
    mnt = tmp_path / "small"
    mnt.mkdir()
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mnt)],
                         capture_output=True, text=True)
    if res.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here (needs root): {res.stderr.strip()}")
    yield mnt
    subprocess.run(["umount", "-l", str(mnt)], check=False)


def test_a_full_disk_fails_the_run_and_keeps_the_catalog(small_disk):
    import numpy as np
    root = small_disk / "s"
    with Store.open(root) as st, st.write_lock():
        process(st, "a" * 64, "run-1")
        filler = small_disk / "filler"
        with open(filler, "wb") as f:                      # leave about 100 kB free
            try:
                f.write(b"\0" * (2 * 1024 * 1024 - os.path.getsize(root / "catalog.sqlite") - 400_000))
            except OSError:
                pass
        st.begin_run("e" * 64, "run-2", "reference", "2026-12-12", "/in/2.mcap", 1)
        big = {"passes": pd.DataFrame({"x": np.random.default_rng(0).random(500_000)})}
        with pytest.raises(StoreError, match="disk full"):
            st.finish_run("e" * 64, big)
    with Store.open(root) as st:
        assert st.lookup("a" * 64).status == "done"
        assert st.lookup("e" * 64).status in ("failed", "running")
        assert len(st.read_table("passes")) == 3
        assert not (root / ".staging" / ("e" * 64)).exists()
    filler.unlink()
    with Store.open(root) as st, st.write_lock():      # space again: the store works on
        process(st, "f" * 64, "run-3")
        assert len(st.read_table("passes")) == 6


def test_open_refuses_what_is_not_a_store(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(StoreError, match="not a folder"):
        Store.open(tmp_path / "file")
    with pytest.raises(StoreError, match="no such store"):
        Store.open(tmp_path / "absent", create=False)


# ---- retention -------------------------------------------------------------------------

def process_with_files(store, sha, date, rrd_bytes=1000, estimates_rows=100):
    """A done run of ``date`` with a recording, estimates and a damage table, staged as a
    worker stages them."""
    run_id = f"run-{sha[0]}"
    store.begin_run(sha, run_id, "reference", date, f"/in/{run_id}.mcap", 123)
    staging = store.staging_path(sha)
    staging.mkdir(parents=True)
    (staging / f"{run_id}.rrd").write_bytes(os.urandom(rrd_bytes))
    pd.DataFrame({"t_ns": range(estimates_rows), "fz_N": 1.0}).to_parquet(staging / "estimates.parquet")
    tables(1)["passes"].to_parquet(staging / "passes.parquet", index=False)
    return store.finish_run(sha, None, timings_s={"total": 1.0})


def files_of(root, pattern):
    return sorted(p.relative_to(root).as_posix() for p in (root / "runs").rglob(pattern))


def test_retention_by_nights_removes_only_old_recordings(tmp_path):
    root = tmp_path / "s"
    dates = ["2026-12-01", "2026-12-02", "2026-12-02", "2026-12-05"]      # three nights
    with Store.open(root) as st, st.write_lock():
        for k, date in enumerate(dates):
            process_with_files(st, "abcd"[k] * 64, date)
        catalog = st.catalog()
        passes = st.read_table("passes")
        rrd_before = files_of(root, "*.rrd")
        gone = st.prune("recording", keep_nights=2)
        assert sorted(p.file for p in gone) == rrd_before[:1]               # the night of 12-01
        assert {p.rule for p in gone} == {"older than the last 2 nights"}
        assert files_of(root, "*.rrd") == rrd_before[1:]
        assert len(files_of(root, "estimates.parquet")) == len(files_of(root, "passes.parquet")) == 4
        pd.testing.assert_frame_equal(st.catalog(), catalog)                # no row touched
        pd.testing.assert_frame_equal(st.read_table("passes"), passes)
        assert st.prune("recording", keep_nights=2) == []                   # nothing more to do
        assert st.pruned_kinds() == {"a" * 64: ["recording"]}
        summary = st.retention_summary().set_index("kind")
    assert summary.loc["recording", ["kept", "kept_bytes", "removed", "removed_bytes"]].tolist() == [3, 3000, 1, 1000]
    assert summary.loc["estimates", "kept"] == 4 and summary.loc["estimates", "removed"] == 0


def test_retention_by_size_keeps_the_newest_files_that_fit(tmp_path):
    root = tmp_path / "s"
    with Store.open(root) as st, st.write_lock():
        for sha, date, size in (("a", "2026-12-01", 100), ("b", "2026-12-02", 5000), ("c", "2026-12-03", 3000),
                                ("d", "2026-12-04", 4000)):
            process_with_files(st, sha * 64, date, rrd_bytes=size)
        gone = st.prune("recording", max_bytes=8000)
        kept = files_of(root, "*.rrd")
    # newest first: d (4000) and c (3000) fit in 8000; b does not, and a, older, goes too
    assert [p.content_sha256[0] for p in gone] == ["b", "a"]
    assert all("beyond 8e-06 GB" in p.rule for p in gone)
    assert [Path(k).parts[3][-12:] for k in kept] == ["c" * 12, "d" * 12]


def test_retention_removes_nothing_outside_the_store(tmp_path, caplog):
    root = tmp_path / "s"
    victim_dir = tmp_path / "victim" / "facility=x" / "date=y" / "run=z"
    victim_dir.mkdir(parents=True)
    victim = victim_dir / "precious.rrd"
    victim.write_bytes(b"keep me")
    with Store.open(root) as st, st.write_lock():
        process_with_files(st, "a" * 64, "2026-12-01")
        process_with_files(st, "b" * 64, "2026-12-02")
        rec = st.lookup("b" * 64)
        (root / rec.partition / "link.rrd").symlink_to(victim)              # a link in a run folder
        st.db.execute("UPDATE runs SET partition = ? WHERE content_sha256 = ?",     # a tampered catalog
                      ("runs/../../victim/facility=x/date=y/run=z", "a" * 64))
        with caplog.at_level("WARNING", logger="aptlab.store"):
            assert st.prune("recording", keep_nights=1) == []             # b is the last night
            gone = st.prune("recording", max_bytes=1)
    assert [Path(p.file).name for p in gone] == ["run-b.rrd"]              # the link is not followed
    assert victim.read_bytes() == b"keep me"
    assert "not a run folder inside" in caplog.text
    assert (root / rec.partition / "link.rrd").is_symlink()


def test_pruning_needs_the_write_lock(tmp_path):
    with Store.open(tmp_path / "s") as st:
        with pytest.raises(StoreError, match="write lock"):
            st.prune("recording", keep_nights=1)
        with st.write_lock(), pytest.raises(InputError, match="unknown kind 'damage_passes'"):
            st.prune("damage_passes", keep_nights=1)
