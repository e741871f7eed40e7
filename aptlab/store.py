"""The results store: a SQLite catalog and per-run Parquet tables in one folder.

Layout of a store folder::

    catalog.sqlite          runs: content hash, status, reason, stages skipped, timings,
                            versions, quality; pruned: the files retention removed
                            (:meth:`Store.prune`); skipped_files: the files of the incoming
                            folder the last night did not process, and why
    runs/facility=F/date=D/run=R/<table>.parquet   (Hive partitions: pandas, DuckDB, Spark)
    .staging/               tables being written (never read)
    .lock                   held by the process that writes (one nightly at a time)

A run is identified by the SHA-256 of its file's bytes, not by its name, so the same
file under another name counts once. Its tables are written into ``.staging`` and
moved into place with one ``rename``; only then does a catalog transaction mark the
run done. A process killed at any point leaves either no trace of the run or a
``running`` row and perhaps an orphan folder, which the next open clears, so the run
is processed again and never counted twice. Readers only read runs the catalog says
are done. Retention (:meth:`Store.prune`) removes only the files of :data:`PRUNABLE`
(recordings, decimated estimates), never a catalog row or a damage table.

The catalog's schema carries its version (SQLite's ``user_version``,
:data:`SCHEMA_VERSION`); opening a store of an earlier version migrates it in one
transaction, and a store of a later version is refused.
"""

from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import logging
import os
import shutil
import sqlite3
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator, Mapping

import pandas as pd

from aptlab import __version__
from aptlab.damage import DamageResult
from aptlab.errors import AptlabError, InputError
from aptlab.runlog import safe_run_id

log = logging.getLogger(__name__)

DONE = ("done", "done_with_losses", "partial")
"""The statuses of a processed run: its tables are in the store and it is not tried again.
``partial``: a stage the run lacked the signals for was skipped (``skipped_stages_json``)."""
_DONE_SQL = f"({', '.join('?' * len(DONE))})"
"""The placeholders of :data:`DONE` in a query."""
STORE_ENTRIES = ("catalog.sqlite", "catalog.sqlite-wal", "catalog.sqlite-shm", "catalog.sqlite-journal",
                 "runs", "reports", "cache", ".staging", ".lock")
"""The names a store folder holds of its own (:meth:`Store.owns`)."""
SCHEMA_VERSION = 2
"""Version of the catalog's schema: 1 (``user_version`` 0) had no partial runs and no
skipped files; 2 adds the status ``partial``, ``runs.skipped_stages_json`` and the
``skipped_files`` table."""
PRUNABLE = {"recording": "*.rrd", "estimates": "estimates.parquet"}
"""What retention may remove from a run's folder: kind -> file pattern. Nothing else."""

_RUNS = """
CREATE TABLE IF NOT EXISTS {name} (
    content_sha256   TEXT PRIMARY KEY,
    run_id           TEXT NOT NULL,
    facility_id      TEXT NOT NULL,
    run_date         TEXT NOT NULL,
    partition        TEXT,
    source_path      TEXT NOT NULL,
    size_bytes       INTEGER NOT NULL,
    status           TEXT NOT NULL CHECK (status IN ('running','done','done_with_losses','partial','failed')),
    reason           TEXT,
    started_at_ns    INTEGER NOT NULL,
    finished_at_ns   INTEGER,
    timings_json     TEXT,
    quality_json     TEXT,
    software_version TEXT NOT NULL,
    attempts         INTEGER NOT NULL DEFAULT 1,
    skipped_stages_json TEXT,
    channel_map_json TEXT
)"""
_RUNS_V1_COLUMNS = ("content_sha256, run_id, facility_id, run_date, partition, source_path, size_bytes, status, "
                    "reason, started_at_ns, finished_at_ns, timings_json, quality_json, software_version, attempts")

_SCHEMA = [_RUNS.format(name="runs"), """
CREATE TABLE IF NOT EXISTS names (
    source_path      TEXT NOT NULL,
    content_sha256   TEXT NOT NULL REFERENCES runs(content_sha256),
    seen_at_ns       INTEGER NOT NULL,
    PRIMARY KEY (source_path, content_sha256)
)""", """
CREATE TABLE IF NOT EXISTS pruned (
    content_sha256   TEXT NOT NULL REFERENCES runs(content_sha256),
    kind             TEXT NOT NULL,
    file             TEXT NOT NULL,
    size_bytes       INTEGER NOT NULL,
    rule             TEXT NOT NULL,
    pruned_at_ns     INTEGER NOT NULL,
    PRIMARY KEY (content_sha256, file)
)""", """
CREATE TABLE IF NOT EXISTS rig_states (
    content_sha256   TEXT PRIMARY KEY REFERENCES runs(content_sha256),
    facility_id      TEXT NOT NULL,
    state_json       TEXT NOT NULL
)""", """
CREATE TABLE IF NOT EXISTS skipped_files (
    source_path      TEXT PRIMARY KEY,
    incoming         TEXT NOT NULL,
    content_sha256   TEXT,
    reason           TEXT NOT NULL,
    first_seen_ns    INTEGER NOT NULL,
    last_seen_ns     INTEGER NOT NULL
)"""]


class StoreError(AptlabError):
    """The store cannot be opened or written."""


class StoreBusyError(StoreError):
    """Another process holds the store's write lock."""


@dataclass(frozen=True)
class Pruned:
    """One file retention removed: its run, kind (a key of :data:`PRUNABLE`), path
    relative to the store, size [bytes] and the rule that removed it."""

    content_sha256: str
    kind: str
    file: str
    size_bytes: int
    rule: str


@dataclass(frozen=True)
class SkippedFile:
    """A file of the incoming folder a night did not process: its path, why, its content
    hash (None for a file not read) and when a night first named it for this reason
    [UTC epoch ns; 0 until recorded]."""

    source_path: str
    reason: str
    content_sha256: str | None = None
    first_seen_ns: int = 0


@dataclass(frozen=True)
class RunRecord:
    """One row of the catalog."""

    content_sha256: str
    run_id: str
    facility_id: str
    run_date: str
    partition: str | None
    source_path: str
    status: str
    reason: str | None
    attempts: int


def content_hash(path: str | os.PathLike, block: int = 1 << 20) -> str:
    """SHA-256 of a file's bytes, read in blocks [hex]."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(block):
            h.update(chunk)
    return h.hexdigest()


class Store:
    """A store folder; see the module docstring. Open it with :meth:`open`."""

    def __init__(self, root: Path, db: sqlite3.Connection) -> None:
        self.root = root
        self.db = db
        self._locked = False

    # ---- opening and locking ---------------------------------------------------------
    @classmethod
    def open(cls, root: str | os.PathLike, create: bool = True) -> "Store":
        """Open (or create) the store at ``root`` and clear what a killed writer left."""
        root = Path(root)
        if not root.exists():
            if not create:
                raise StoreError(f"{root}: no such store")
            root.mkdir(parents=True)
        elif not root.is_dir():
            raise StoreError(f"{root}: not a folder")
        if not create and not (root / "catalog.sqlite").exists():
            raise StoreError(f"{root}: not an aptlab store (no catalog.sqlite)")
        try:
            db = sqlite3.connect(root / "catalog.sqlite", timeout=30.0, isolation_level=None)
            db.execute("PRAGMA journal_mode=WAL")
            db.execute("PRAGMA synchronous=FULL")
            _create_or_migrate(db, root / "catalog.sqlite")
            db.execute("PRAGMA foreign_keys=ON")
        except sqlite3.DatabaseError as exc:
            raise StoreError(f"{root / 'catalog.sqlite'}: cannot open the catalog ({exc})") from None
        return cls(root, db)

    def close(self) -> None:
        self.db.close()

    def __enter__(self) -> "Store":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def owns(self, path: str | os.PathLike) -> bool:
        """Whether ``path`` is one of the store's own files or folders (:data:`STORE_ENTRIES`),
        as when the store is inside the incoming folder."""
        try:
            rel = Path(path).resolve().relative_to(self.root.resolve())
        except ValueError:
            return False
        return bool(rel.parts) and rel.parts[0] in STORE_ENTRIES

    @contextmanager
    def write_lock(self, wait_s: float = 0.0) -> Iterator[None]:
        """Hold the store's exclusive write lock; wait up to ``wait_s`` [s] for it.

        Raises :class:`StoreBusyError` naming the holder when it stays taken. The lock
        is an OS file lock, released by the kernel if the holder dies.
        """
        path = self.root / ".lock"
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        deadline = time.monotonic() + wait_s
        try:
            while True:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    break
                except BlockingIOError:
                    if time.monotonic() >= deadline:
                        holder = os.pread(fd, 200, 0).decode(errors="replace").strip() or "another process"
                        raise StoreBusyError(f"{self.root}: the store is being written by {holder}; "
                                             f"try again when it has finished") from None
                    time.sleep(0.2)
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"pid {os.getpid()} since {time.strftime('%Y-%m-%d %H:%M:%S')}".encode(), 0)
            self._recover()
            self._locked = True
            yield
        finally:
            self._locked = False
            os.close(fd)             # closing releases the lock

    def _recover(self) -> None:
        """Clear what a killed writer left: staging folders, orphan run folders, 'running' rows."""
        shutil.rmtree(self.root / ".staging", ignore_errors=True)
        done = {r.partition for r in self.runs() if r.status in DONE and r.partition}
        runs_dir = self.root / "runs"
        if runs_dir.exists():
            for part in runs_dir.glob("facility=*/date=*/run=*"):
                if str(part.relative_to(self.root)) not in done:
                    shutil.rmtree(part, ignore_errors=True)
        self.db.execute("BEGIN IMMEDIATE")
        self.db.execute("DELETE FROM names WHERE content_sha256 IN "
                        "(SELECT content_sha256 FROM runs WHERE status = 'running')")
        self.db.execute("DELETE FROM runs WHERE status = 'running'")
        self.db.execute("COMMIT")

    # ---- catalog -----------------------------------------------------------------------
    def lookup(self, sha256: str) -> RunRecord | None:
        row = self.db.execute(
            "SELECT content_sha256, run_id, facility_id, run_date, partition, source_path, status, "
            "reason, attempts FROM runs WHERE content_sha256 = ?", (sha256,)).fetchone()
        return RunRecord(*row) if row else None

    def runs(self) -> list[RunRecord]:
        rows = self.db.execute(
            "SELECT content_sha256, run_id, facility_id, run_date, partition, source_path, status, "
            "reason, attempts FROM runs ORDER BY run_date, run_id").fetchall()
        return [RunRecord(*r) for r in rows]

    def catalog(self) -> pd.DataFrame:
        """The whole runs table as a DataFrame."""
        return pd.read_sql_query("SELECT * FROM runs ORDER BY run_date, run_id", self.db)

    def note_name(self, source_path: str, sha256: str) -> None:
        """Remember that ``source_path`` held the run ``sha256`` (a renamed copy, say)."""
        self.db.execute("INSERT OR IGNORE INTO names VALUES (?, ?, ?)", (source_path, sha256, time.time_ns()))

    def begin_run(self, sha256: str, run_id: str, facility_id: str, run_date: str,
                  source_path: str, size_bytes: int) -> None:
        """Record that processing of a run starts (status ``running``)."""
        run_id = safe_run_id(run_id, sanitise=True)
        facility_id = safe_run_id(facility_id, sanitise=True)
        _check_date(run_date)
        self.db.execute("BEGIN IMMEDIATE")
        try:
            prev = self.db.execute("SELECT attempts FROM runs WHERE content_sha256 = ?", (sha256,)).fetchone()
            attempts = 1 + (prev[0] if prev else 0)
            self.db.execute("DELETE FROM names WHERE content_sha256 = ?", (sha256,))
            self.db.execute("DELETE FROM pruned WHERE content_sha256 = ?", (sha256,))
            self.db.execute("DELETE FROM runs WHERE content_sha256 = ?", (sha256,))
            self.db.execute(
                "INSERT INTO runs (content_sha256, run_id, facility_id, run_date, source_path, size_bytes,"
                " status, started_at_ns, software_version, attempts) VALUES (?,?,?,?,?,?,?,?,?,?)",
                (sha256, run_id, facility_id, run_date, source_path, size_bytes, "running",
                 time.time_ns(), f"aptlab {__version__}", attempts))
            self.db.execute("INSERT OR IGNORE INTO names VALUES (?, ?, ?)", (source_path, sha256, time.time_ns()))
            self.db.execute("COMMIT")
        except BaseException:
            self.db.execute("ROLLBACK")
            raise

    def finish_run(self, sha256: str, tables: Mapping[str, pd.DataFrame] | None, *, losses: bool = False,
                   reason: str | None = None, timings_s: Mapping[str, float] | None = None,
                   quality: Mapping | None = None, rig_state: Mapping | None = None,
                   skipped_stages: Mapping[str, str] | None = None,
                   channel_map: Mapping[str, str] | None = None) -> RunRecord:
        """Write a run's tables into place, then mark it done in one transaction.

        ``tables=None`` takes what a worker already wrote into :meth:`staging_path`.
        ``rig_state`` is the twin update's fits, which later runs of the facility start
        from (:meth:`rig_states`). ``skipped_stages`` (stage -> why) makes the run
        ``partial``; else it is ``done``, or ``done_with_losses`` with ``losses``.
        ``channel_map`` is the map the run was read with (its path, name and sha256).
        """
        rec = self.lookup(sha256)
        if rec is None or rec.status != "running":
            raise StoreError(f"{self.root}: run {sha256[:12]} was not begun")
        partition = _partition(rec)
        staging = self.root / ".staging" / sha256
        target = self.root / partition
        try:
            if tables is not None:
                shutil.rmtree(staging, ignore_errors=True)
            staging.mkdir(parents=True, exist_ok=True)
            for name, table in (tables or {}).items():
                if not _is_safe_table_name(name):
                    raise InputError(f"table name {name!r} is not a plain name")
                table.to_parquet(staging / f"{name}.parquet", index=False)
            _fsync_dir(staging)
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.rmtree(target, ignore_errors=True)
            os.rename(staging, target)
            _fsync_dir(target.parent)
        except OSError as exc:
            shutil.rmtree(staging, ignore_errors=True)
            shutil.rmtree(target, ignore_errors=True)
            reason = "disk full" if exc.errno == errno.ENOSPC else f"cannot write tables ({exc.strerror or exc})"
            self.fail_run(sha256, reason)
            raise StoreError(f"{self.root}: {reason}") from None
        status = "partial" if skipped_stages else "done_with_losses" if losses else "done"
        self.db.execute("BEGIN IMMEDIATE")
        self.db.execute("UPDATE runs SET status = ?, reason = ?, partition = ?, finished_at_ns = ?,"
                        " timings_json = ?, quality_json = ?, skipped_stages_json = ?, channel_map_json = ?"
                        " WHERE content_sha256 = ?",
                        (status, reason, partition, time.time_ns(), json.dumps(dict(timings_s or {})),
                         json.dumps(quality or {}, default=str),
                         json.dumps(dict(skipped_stages)) if skipped_stages else None,
                         json.dumps(dict(channel_map)) if channel_map else None, sha256))
        if rig_state is not None:
            self.db.execute("INSERT OR REPLACE INTO rig_states VALUES (?, ?, ?)",
                            (sha256, rec.facility_id, json.dumps(rig_state)))
        self.db.execute("COMMIT")
        return self.lookup(sha256)

    def rig_states(self) -> dict[str, dict]:
        """Per facility id, the rig state of its last done run that left one."""
        rows = self.db.execute(       # only the newest per facility is read (a store keeps years of them)
            "SELECT facility_id, state_json FROM (SELECT s.facility_id, s.state_json, ROW_NUMBER() OVER"
            " (PARTITION BY s.facility_id ORDER BY r.finished_at_ns DESC) AS newest FROM rig_states s"
            f" JOIN runs r USING (content_sha256) WHERE r.status IN {_DONE_SQL})"
            " WHERE newest = 1", DONE).fetchall()
        return {facility: json.loads(state) for facility, state in rows}

    def staging_path(self, sha256: str) -> Path:
        """Where a worker writes a run's tables before :meth:`finish_run` moves them."""
        return self.root / ".staging" / sha256

    def fail_run(self, sha256: str, reason: str) -> None:
        """Mark a run failed with its reason (one line); it keeps no tables."""
        shutil.rmtree(self.staging_path(sha256), ignore_errors=True)
        try:
            self.db.execute("UPDATE runs SET status = 'failed', reason = ?, finished_at_ns = ? "
                            "WHERE content_sha256 = ?", (reason.splitlines()[0][:500], time.time_ns(), sha256))
        except sqlite3.OperationalError:   # the disk is full even for the catalog: the
            pass                           # row stays 'running' and the next open clears it

    def forget_failed(self, sha256: str) -> None:
        """Remove the failed row of a content (one found since not to be a run)."""
        rec = self.lookup(sha256)
        if rec is None or rec.status != "failed":
            return
        self.db.execute("BEGIN IMMEDIATE")
        for table in ("names", "pruned", "rig_states", "runs"):
            self.db.execute(f"DELETE FROM {table} WHERE content_sha256 = ?", (sha256,))
        self.db.execute("COMMIT")

    # ---- files not processed ---------------------------------------------------------
    def set_skipped_files(self, incoming: str | os.PathLike, files: Iterable[SkippedFile]) -> list[SkippedFile]:
        """Record the files of the folder ``incoming`` a night did not process, in place of
        those the last night over that folder recorded (a file gone or processed since
        leaves the list). A file named before for the same reason keeps the time it was
        first named; returns the files as recorded."""
        folder, now = str(Path(incoming).resolve()), time.time_ns()
        self.db.execute("BEGIN IMMEDIATE")
        try:
            before = dict(((path, reason), first) for path, reason, first in self.db.execute(
                "SELECT source_path, reason, first_seen_ns FROM skipped_files WHERE incoming = ?", (folder,)))
            self.db.execute("DELETE FROM skipped_files WHERE incoming = ?", (folder,))
            out = []
            for f in files:
                f = SkippedFile(f.source_path, f.reason, f.content_sha256, before.get((f.source_path, f.reason), now))
                self.db.execute("INSERT OR REPLACE INTO skipped_files VALUES (?, ?, ?, ?, ?, ?)",
                                (f.source_path, folder, f.content_sha256, f.reason, f.first_seen_ns, now))
                out.append(f)
            self.db.execute("COMMIT")
        except BaseException:
            self.db.execute("ROLLBACK")
            raise
        return out

    def skipped_files(self) -> list[SkippedFile]:
        """The files the last night over each incoming folder did not process, by path."""
        rows = self.db.execute("SELECT source_path, reason, content_sha256, first_seen_ns FROM skipped_files"
                               " ORDER BY source_path").fetchall()
        return [SkippedFile(*row) for row in rows]

    # ---- retention ---------------------------------------------------------------------
    def prune(self, kind: str, keep_nights: int = 0, max_bytes: int = 0) -> list[Pruned]:
        """Remove the ``kind`` files (:data:`PRUNABLE`) of the done runs beyond the limits.

        Kept are the files of the runs of the newest ``keep_nights`` run dates (0: all)
        and, of those, the newest whose total stays within ``max_bytes`` (0: no limit).
        Each removal is logged and recorded in the ``pruned`` table; the run's row and
        its other tables stay. Only under :meth:`write_lock`. A catalog partition that
        does not resolve to a run folder inside ``STORE/runs`` is skipped with a warning.
        """
        if kind not in PRUNABLE:
            raise InputError(f"retention: unknown kind {kind!r}; expected one of {', '.join(PRUNABLE)}")
        if not self._locked:
            raise StoreError(f"{self.root}: pruning needs the store's write lock")
        rows = self.db.execute(
            "SELECT content_sha256, run_date, partition FROM runs WHERE partition IS NOT NULL AND status IN "
            f"{_DONE_SQL} ORDER BY run_date DESC, finished_at_ns DESC, content_sha256", DONE).fetchall()
        nights = sorted({date for _, date, _ in rows}, reverse=True)
        recent = set(nights[:keep_nights]) if keep_nights else set(nights)
        kept_bytes, full, out = 0, False, []
        for sha, date, partition in rows:
            for path in _prunable_files(self._run_folder(partition), kind):
                size = path.stat().st_size
                full = full or bool(max_bytes) and kept_bytes + size > max_bytes   # older ones go too
                if date not in recent:
                    rule = f"older than the last {keep_nights} nights"
                elif full:
                    rule = f"beyond {max_bytes / 1e9:g} GB of newer {kind} files"
                else:
                    kept_bytes += size
                    continue
                out.append(self._remove(Pruned(sha, kind, str(path.relative_to(self.root)), size, rule)))
        return [p for p in out if p is not None]

    @property
    def twin_cache(self) -> Path:
        """Where the nightly's twin keeps its steady revolutions (re-computable)."""
        return self.root / "cache" / "twin"

    def prune_twin_cache(self, max_bytes: int) -> list[Pruned]:
        """Remove the least recently used revolutions of :attr:`twin_cache` beyond
        ``max_bytes`` (0: no limit); only under :meth:`write_lock`."""
        if not self._locked:
            raise StoreError(f"{self.root}: pruning needs the store's write lock")
        files = sorted(self.twin_cache.glob("*.npz"), key=lambda p: p.stat().st_mtime, reverse=True)
        kept, out = 0, []
        for path in files:
            size = path.stat().st_size
            kept += size
            if max_bytes and kept > max_bytes:
                path.unlink(missing_ok=True)
                out.append(Pruned("", "twin_cache", str(path.relative_to(self.root)), size,
                                  f"beyond {max_bytes / 1e9:g} GB of more recently used revolutions"))
        return out

    def _run_folder(self, partition: str) -> Path | None:
        """The folder of a catalog partition, if it resolves to a run folder inside STORE/runs."""
        runs = (self.root / "runs").resolve()
        folder = (self.root / partition).resolve()
        if folder.parent.parent.parent != runs or not folder.name.startswith("run="):
            log.warning("retention: partition %r of the catalog is not a run folder inside %s; "
                        "nothing removed there", partition, runs)
            return None
        return folder if folder.is_dir() else None

    def _remove(self, item: Pruned) -> Pruned | None:
        """Delete one file and record it; None (and a warning) if the OS refuses."""
        try:
            (self.root / item.file).unlink()
        except OSError as exc:
            log.warning("retention: cannot remove %s (%s)", item.file, exc.strerror or exc)
            return None
        self.db.execute("INSERT OR REPLACE INTO pruned VALUES (?, ?, ?, ?, ?, ?)",
                        (item.content_sha256, item.kind, item.file, item.size_bytes, item.rule, time.time_ns()))
        log.info("retention: removed %s (%.1f MB): %s", item.file, item.size_bytes / 1e6, item.rule)
        return item

    def retention_summary(self) -> pd.DataFrame:
        """Per kind of :data:`PRUNABLE`: files kept and removed, their sizes [bytes] and
        the time of the last removal [UTC epoch ns, 0 if none]."""
        kept = {kind: [0, 0] for kind in PRUNABLE}
        for rec in self.runs():
            folder = self._run_folder(rec.partition) if rec.status in DONE and rec.partition else None
            for kind in PRUNABLE:
                for path in _prunable_files(folder, kind):
                    kept[kind][0] += 1
                    kept[kind][1] += path.stat().st_size
        rows = []
        for kind, (n, size) in kept.items():
            gone = self.db.execute("SELECT COUNT(*), COALESCE(SUM(size_bytes), 0), COALESCE(MAX(pruned_at_ns), 0)"
                                   " FROM pruned WHERE kind = ?", (kind,)).fetchone()
            rows.append({"kind": kind, "kept": n, "kept_bytes": size, "removed": gone[0],
                         "removed_bytes": gone[1], "last_removed_ns": gone[2]})
        return pd.DataFrame(rows)

    def pruned_kinds(self) -> dict[str, list[str]]:
        """content_sha256 -> the kinds of file retention removed from that run."""
        out: dict[str, list[str]] = {}
        for sha, kind in self.db.execute("SELECT DISTINCT content_sha256, kind FROM pruned ORDER BY kind"):
            out.setdefault(sha, []).append(kind)
        return out

    # ---- reading -----------------------------------------------------------------------
    def read_table(self, name: str) -> pd.DataFrame:
        """One table over every done run, with the partition columns (facility, date, run)."""
        if not _is_safe_table_name(name):
            raise InputError(f"table name {name!r} is not a plain name")
        frames = []
        for rec in self.runs():
            if rec.status not in DONE or not rec.partition:
                continue
            path = self.root / rec.partition / f"{name}.parquet"
            if path.exists():
                frame = pd.read_parquet(path)
                frame.insert(0, "content_sha256", rec.content_sha256)
                frame.insert(0, "run", rec.partition.rsplit("run=", 1)[1])
                frame.insert(0, "date", rec.run_date)
                frame.insert(0, "facility", rec.facility_id)
                frames.append(frame)
        return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


    def run_tables(self, rec: RunRecord, names: Iterable[str]) -> dict[str, pd.DataFrame]:
        """Those of ``names`` that one done run has."""
        out = {}
        for name in names:
            path = self.root / (rec.partition or "") / f"{name}.parquet"
            if rec.partition and path.exists():
                out[name] = pd.read_parquet(path)
        return out


def _create_or_migrate(db: sqlite3.Connection, path: Path) -> None:
    """Create the catalog's tables, or bring an earlier schema to :data:`SCHEMA_VERSION`,
    in one transaction (foreign keys off: the runs table is rebuilt)."""
    if db.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION:
        return                                          # as it should be: nothing written
    db.execute("PRAGMA foreign_keys=OFF")
    db.execute("BEGIN IMMEDIATE")
    try:
        version = db.execute("PRAGMA user_version").fetchone()[0]
        if version > SCHEMA_VERSION:
            raise StoreError(f"{path}: catalog schema {version} is of a later aptlab (this one reads "
                             f"up to {SCHEMA_VERSION}); update aptlab")
        if version < SCHEMA_VERSION and db.execute("SELECT 1 FROM sqlite_master WHERE name = 'runs'").fetchone():
            db.execute(_RUNS.format(name="runs_v2"))         # a CHECK changes: the table is rebuilt
            db.execute(f"INSERT INTO runs_v2 ({_RUNS_V1_COLUMNS}) SELECT {_RUNS_V1_COLUMNS} FROM runs")
            db.execute("DROP TABLE runs")
            db.execute("ALTER TABLE runs_v2 RENAME TO runs")
            log.info("%s: catalog schema %d migrated to %d", path, max(version, 1), SCHEMA_VERSION)
        for statement in _SCHEMA:
            db.execute(statement)
        if db.execute("PRAGMA foreign_key_check").fetchone() is not None:
            raise StoreError(f"{path}: the catalog's references are broken; restore it from a backup")
        db.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
        db.execute("COMMIT")
    except BaseException:
        db.execute("ROLLBACK")
        raise


def _prunable_files(folder: Path | None, kind: str) -> list[Path]:
    """The regular files (not symlinks) of ``kind`` directly in a run folder."""
    if folder is None:
        return []
    return sorted(p for p in folder.glob(PRUNABLE[kind]) if p.is_file() and not p.is_symlink())


def _partition(rec: RunRecord) -> str:
    """runs/facility=F/date=D/run=R: R is the sanitised run id plus a hash prefix, so two
    different files with one run id never share a folder."""
    return (f"runs/facility={safe_run_id(rec.facility_id, sanitise=True)}/date={rec.run_date}/"
            f"run={safe_run_id(rec.run_id, sanitise=True)}-{rec.content_sha256[:12]}")


def _check_date(value: str) -> None:
    try:
        time.strptime(value, "%Y-%m-%d")
    except ValueError:
        raise InputError(f"run date {value!r} is not YYYY-MM-DD") from None


def _is_safe_table_name(name: str) -> bool:
    return name.isidentifier()


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def skipped_stages_text(stages: Mapping[str, str] | str | None) -> str:
    """A partial run's skipped stages in one line (``twin: why; compare: needs the
    twin``), from the mapping or the catalog's ``skipped_stages_json``; "" for none."""
    if isinstance(stages, str):
        stages = json.loads(stages)
    if not isinstance(stages, Mapping):          # None, or a catalog's NULL read by pandas
        return ""
    return "; ".join(f"{stage}: {why}" for stage, why in stages.items())


def stored_damage(store: Store, exclude: Iterable[str] = ()) -> DamageResult | None:
    """The exact sum of the damage of every done run in the store, but those whose
    content hash is in ``exclude`` (None if there is none)."""
    skip = set(exclude)
    total = None
    for rec in store.runs():
        if rec.status not in DONE or rec.content_sha256 in skip:
            continue
        t = store.run_tables(rec, ("damage_passes", "damage_cycles", "damage_residues", "damage_meta"))
        if len(t) < 4:
            continue
        result = DamageResult.from_tables({"passes": t["damage_passes"], "cycles": t["damage_cycles"],
                                           "residues": t["damage_residues"],
                                           "meta": json.loads(t["damage_meta"].json.iloc[0])})
        total = result if total is None else total + result
    return total


def cumulative_damage(store: Store) -> pd.DataFrame:
    """Cumulative damage per station and wheel path over every done run of the store."""
    total = stored_damage(store)
    return pd.DataFrame() if total is None else total.station_table()
