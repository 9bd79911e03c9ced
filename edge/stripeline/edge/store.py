"""The edge's local part store: SQLite in WAL mode, a bounded memory hold when the disk refuses, retention by age and size."""

from __future__ import annotations

import collections
import json
import logging
import os
import secrets
import shutil
import sqlite3
import threading
import time
import uuid
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .errors import StripelineError

log = logging.getLogger(__name__)


class StoreError(StripelineError):
    """The part store cannot be opened or written; the message names the file."""


SCHEMA = """
CREATE TABLE IF NOT EXISTS parts (
    seq        INTEGER PRIMARY KEY AUTOINCREMENT,
    part_id    TEXT NOT NULL UNIQUE,
    station    TEXT NOT NULL,
    t          REAL NOT NULL,
    record     TEXT NOT NULL,
    heightmap  BLOB,
    hm_meta    TEXT,
    delivered  REAL,
    uid        TEXT,
    boot_id    TEXT
);
CREATE INDEX IF NOT EXISTS parts_pending ON parts (delivered) WHERE delivered IS NULL;
CREATE INDEX IF NOT EXISTS parts_t ON parts (t);
"""


@dataclass(frozen=True)
class StoredPart:
    seq: int
    part_id: str
    record: dict            # the published JSON: measurements + station, seq, t, id, uid, boot_id
    heightmap: np.ndarray | None
    hm_meta: dict | None
    delivered: float | None
    durable: bool = True    # False: held in memory only (the disk refused it); written when it can be


@dataclass(frozen=True)
class StoreLimits:
    """Retention and budget (station.toml [store], docs/station.md). Delivered parts older than `keep_hours`
    are deleted; over `max_mb` the oldest delivered parts go first, but never one younger than
    `min_keep_hours` (a shift); an undelivered part is never deleted. A part is not written when the store
    would pass `max_mb` or the disk would keep less than `min_free_mb`: it is held in memory (at most
    `hold_parts`, published anyway) and written once there is room."""

    keep_hours: float = 24.0
    min_keep_hours: float = 8.0
    max_mb: float = 2048.0
    min_free_mb: float = 256.0
    hold_parts: int = 256


# what a row costs beyond its record and height map (SQLite page and index overhead, generous)
ROW_OVERHEAD_BYTES = 512
PRUNE_BATCH = 50       # rows deleted per transaction (~15 ms here): a prune never holds the store for long


class PartStore:
    """Durable, ordered part log. Thread-safe (one connection behind a lock; SQLite serialises anyway).

    `seq` is the store's monotonically increasing number (kept in the file, so it survives restarts and
    never repeats; a part held in memory keeps the seq it was given);
    `part_id` is a globally unique id (station + uuid), so dashboards can de-duplicate across stations;
    `uid` (uuid4 hex) is the part's identity on Zenoh and `boot_id` (16 hex digits, new each time a store is
    opened, i.e. each daemon run) says which run measured it: a store that restarts at seq 1 (a new file)
    cannot make a dashboard hide its new parts.

    When the disk refuses a part (full, over `limits.max_mb`, an SQLite error) `add` still returns it, with
    `durable` False: it waits in a bounded memory hold that `pending`, `since`, `last` and `mark_delivered`
    see like the file, and `retry_held` writes it later. `counts` says what happened (for status).
    """

    def __init__(self, path, station: str, *, boot_id: str | None = None,
                 limits: StoreLimits = StoreLimits()) -> None:
        self.path = Path(path)
        self.station = station
        self.boot_id = boot_id or secrets.token_hex(8)
        self.limits = limits
        self._memory = str(path) == ":memory:"
        try:
            if not self._memory:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                # the store holds the plant's production record: owner-only (SQLite gives its WAL and
                # shared-memory files the database file's mode)
                os.close(os.open(self.path, os.O_RDWR | os.O_CREAT, 0o600))
                for f in (self.path, Path(f"{self.path}-wal"), Path(f"{self.path}-shm")):
                    if f.exists() and f.stat().st_mode & 0o077:
                        f.chmod(0o600)          # a store made before this rule (0644): closed to others now
            self._db = sqlite3.connect(str(path), check_same_thread=False, isolation_level=None)
            self._db.execute("PRAGMA journal_mode=WAL")
            # synchronous=FULL: a part acknowledged as stored survives a power cut, which is the point.
            self._db.execute("PRAGMA synchronous=FULL")
            self._db.executescript(SCHEMA)
            self._migrate()
            self._next_seq = 1 + max(
                self._db.execute("SELECT COALESCE(MAX(seq), 0) FROM parts").fetchone()[0],
                (self._db.execute("SELECT seq FROM sqlite_sequence WHERE name='parts'").fetchone() or (0,))[0])
        except sqlite3.Error as exc:
            raise StoreError(f"{self.path}: cannot open the part store ({exc}); check the path is writable") from None
        self._lock = threading.Lock()
        self._held: collections.OrderedDict[int, StoredPart] = collections.OrderedDict()   # seq -> part
        self.counts = {"store_failures": 0, "parts_held": 0, "parts_lost": 0, "parts_pruned": 0}
        self.problem: str | None = None      # why the newest part could not be written (None: all written)

    def _migrate(self) -> None:
        """A store written before parts had a uid and boot id gains both columns; its rows get a uid each and
        one boot id for all of them (their runs are unknown), in the columns and in the published record."""
        cols = {row[1] for row in self._db.execute("PRAGMA table_info(parts)")}
        self._db.execute("BEGIN IMMEDIATE")
        try:
            for col in ("uid", "boot_id"):
                if col not in cols:
                    self._db.execute(f"ALTER TABLE parts ADD COLUMN {col} TEXT")
            old = self._db.execute("SELECT seq, record FROM parts WHERE uid IS NULL").fetchall()
            legacy_boot = secrets.token_hex(8)
            for seq, record in old:
                record = json.loads(record)
                record.update(uid=uuid.uuid4().hex, boot_id=legacy_boot)
                self._db.execute("UPDATE parts SET uid=?, boot_id=?, record=? WHERE seq=?",
                                 (record["uid"], legacy_boot, json.dumps(record), seq))
            self._db.execute("COMMIT")
        except BaseException:
            self._db.execute("ROLLBACK")
            raise

    # ---- writing -------------------------------------------------------------------------------

    def add(self, measurements: dict, heightmap: np.ndarray | None = None, hm_meta: dict | None = None,
            t: float | None = None) -> StoredPart:
        """Store one part; returns it with its seq and ids filled in (the record that will be published).
        Never raises for a full or failing disk: the part is then held in memory (`durable` False)."""
        t = time.time() if t is None else float(t)
        uid = uuid.uuid4().hex
        part_id = f"{self.station}-{uid[:12]}"
        if heightmap is not None:
            heightmap = np.ascontiguousarray(heightmap, dtype="<f4")
            hm_meta = dict(hm_meta or {})
            hm_meta.update(shape=list(heightmap.shape), dtype=heightmap.dtype.str)
        with self._lock:
            seq = self._next_seq
            self._next_seq += 1
            record = dict(measurements)
            # the station's own id wins over any id from the pipeline: it must be unique across restarts
            record.update(id=part_id, station=self.station, seq=seq, t=t, uid=uid, boot_id=self.boot_id)
            if hm_meta is not None:
                hm_meta.update(seq=seq, id=part_id)
            part = StoredPart(seq, part_id, record, heightmap, hm_meta, None)
            problem = self._room_for(part) or self._try_write(part)
            if problem is None:
                self.problem = None
                return part
            self.counts["store_failures"] += 1
            self.problem = problem
            self._hold(replace(part, durable=False))
            return self._held[seq] if seq in self._held else replace(part, durable=False)

    def retry_held(self) -> int:
        """Write the parts held in memory, oldest first, while the disk takes them; returns how many are left."""
        with self._lock:
            while self._held:
                seq, part = next(iter(self._held.items()))
                problem = self._room_for(part) or self._try_write(part)
                if problem is not None:
                    self.problem = problem
                    break
                del self._held[seq]
            if not self._held:
                self.problem = None
            return len(self._held)

    def _hold(self, part: StoredPart) -> None:
        """Keep a part the disk refused; when the hold is full the oldest delivered one goes first (it reached
        the plant), else the oldest: counted as lost (the finisher raises it as a fault)."""
        while len(self._held) >= self.limits.hold_parts:
            victim = next((s for s, p in self._held.items() if p.delivered is not None), None)
            self._held.pop(victim if victim is not None else next(iter(self._held)))
            self.counts["parts_lost"] += 1
        self._held[part.seq] = part
        self.counts["parts_held"] = len(self._held)

    @staticmethod
    def _size(part: StoredPart) -> int:
        hm = part.heightmap.nbytes if part.heightmap is not None else 0
        return hm + len(json.dumps(part.record)) + ROW_OVERHEAD_BYTES

    def _room_for(self, part: StoredPart) -> str | None:
        """Why this part may not be written now (None: it may): the store's own budget, the disk's free space."""
        lim = self.limits
        need = self._size(part)
        if self._used_bytes() + need > lim.max_mb * 1e6:
            return f"the store is at its budget (store.max_mb = {lim.max_mb:g}) with undelivered or recent parts"
        if not self._memory:
            free = shutil.disk_usage(self.path.parent).free
            if free - need < lim.min_free_mb * 1e6:
                return f"the disk holding {self.path} has under store.min_free_mb = {lim.min_free_mb:g} MB free"
        return None

    def _try_write(self, part: StoredPart) -> str | None:
        try:
            self._write(part)
        except sqlite3.Error as exc:
            if self._db.in_transaction:
                self._db.execute("ROLLBACK")
            return f"cannot write to {self.path} ({exc})"
        self.counts["parts_held"] = len(self._held)
        return None

    def _write(self, part: StoredPart) -> None:
        blob = part.heightmap.tobytes() if part.heightmap is not None else None
        # one statement, one transaction: the row appears complete or not at all
        self._db.execute(
            "INSERT INTO parts (seq, part_id, station, t, record, heightmap, hm_meta, delivered, uid, boot_id) "
            "VALUES (?,?,?,?,?,?,?,?,?,?)",
            (part.seq, part.part_id, self.station, part.record["t"], json.dumps(part.record), blob,
             json.dumps(part.hm_meta) if part.hm_meta is not None else None, part.delivered,
             part.record["uid"], part.record["boot_id"]))

    def mark_delivered(self, seq: int, t: float | None = None) -> None:
        t = time.time() if t is None else t
        with self._lock:
            held = self._held.get(seq)
            if held is not None:
                if held.delivered is None:
                    self._held[seq] = replace(held, delivered=t)
                return
            self._db.execute("UPDATE parts SET delivered=? WHERE seq=? AND delivered IS NULL", (t, seq))

    # ---- retention -----------------------------------------------------------------------------

    def prune(self, now: float | None = None, max_rows: int | None = None) -> int:
        """Delete delivered parts past retention (docs/station.md), oldest first, at most `max_rows` (None: all
        due) in transactions of PRUNE_BATCH rows, the store free between them; returns how many went.
        Undelivered parts are never deleted, nor any part younger than `limits.min_keep_hours`."""
        now = time.time() if now is None else now
        deleted = 0
        while max_rows is None or deleted < max_rows:
            batch = PRUNE_BATCH if max_rows is None else min(PRUNE_BATCH, max_rows - deleted)
            try:
                n = self._prune_batch(now, batch)
            except sqlite3.Error as exc:    # a full disk can refuse even a delete: retried at the next prune
                self.problem = f"cannot prune {self.path} ({exc})"
                log.warning("%s", self.problem)
                break
            deleted += n
            if n < batch:
                break
        if deleted:
            with self._lock:
                self._db.execute("PRAGMA wal_checkpoint(PASSIVE)")
        return deleted

    def _prune_batch(self, now: float, batch: int) -> int:
        """One transaction: past `keep_hours` first; then, over the budget, the oldest past `min_keep_hours`."""
        lim = self.limits
        with self._lock:
            cur = self._db.execute(
                "DELETE FROM parts WHERE seq IN (SELECT seq FROM parts WHERE delivered IS NOT NULL AND t < ? "
                "ORDER BY t LIMIT ?)", (now - lim.keep_hours * 3600, batch))
            n = cur.rowcount
            if n < batch and self._used_bytes() > lim.max_mb * 1e6 * 0.9:   # some room below the budget
                cur = self._db.execute(
                    "DELETE FROM parts WHERE seq IN (SELECT seq FROM parts WHERE delivered IS NOT NULL AND t < ? "
                    "ORDER BY t LIMIT ?)", (now - lim.min_keep_hours * 3600, batch - n))
                n += cur.rowcount
            self.counts["parts_pruned"] += n
        return n

    def _used_bytes(self) -> int:
        """Bytes the store's rows take (pages in use; freed pages are reused, so the file need not shrink)."""
        pages, free, size = (self._db.execute(f"PRAGMA {p}").fetchone()[0]
                             for p in ("page_count", "freelist_count", "page_size"))
        return (pages - free) * size

    def stats(self) -> dict:
        """The status sample's store fields: bytes in use, parts held in memory, failures, losses, pruned."""
        with self._lock:
            return {"store_bytes": self._used_bytes(), **self.counts, "parts_held": len(self._held)}

    # ---- reading -------------------------------------------------------------------------------

    def pending(self, limit: int = 1000) -> list[StoredPart]:
        """Parts stored (or held) but not yet delivered, oldest first."""
        rows = self._select("WHERE delivered IS NULL ORDER BY seq LIMIT ?", (limit,))
        return self._merge(rows, lambda p: p.delivered is None, limit)

    def since(self, seq: int, limit: int = 1000, with_heightmap: bool = False) -> list[StoredPart]:
        """Parts with seq > `seq`, oldest first (the `parts?since=SEQ` history)."""
        rows = self._select("WHERE seq > ? ORDER BY seq LIMIT ?", (int(seq), limit), with_heightmap)
        return self._merge(rows, lambda p: p.seq > seq, limit)

    def last(self, with_heightmap: bool = True) -> StoredPart | None:
        rows = self._merge(self._select("ORDER BY seq DESC LIMIT 1", (), with_heightmap), lambda p: True, None)
        return rows[-1] if rows else None

    def pending_count(self) -> int:
        with self._lock:
            held = sum(1 for p in self._held.values() if p.delivered is None)
            return held + self._db.execute("SELECT COUNT(*) FROM parts WHERE delivered IS NULL").fetchone()[0]

    def _merge(self, rows: list[StoredPart], want, limit: int | None) -> list[StoredPart]:
        with self._lock:
            held = [p for p in self._held.values() if want(p)]
        if not held:
            return rows
        out = sorted({p.seq: p for p in rows + held}.values(), key=lambda p: p.seq)
        return out if limit is None else out[:limit]

    def _select(self, tail: str, params: tuple, with_heightmap: bool = True) -> list[StoredPart]:
        cols = "seq, part_id, record, " + ("heightmap, hm_meta" if with_heightmap else "NULL, hm_meta") + ", delivered"
        with self._lock:
            rows = self._db.execute(f"SELECT {cols} FROM parts {tail}", params).fetchall()
        out = []
        for seq, part_id, record, blob, meta, delivered in rows:
            meta = json.loads(meta) if meta else None
            hm = None
            if blob is not None and meta is not None:
                hm = np.frombuffer(blob, dtype=meta["dtype"]).reshape(meta["shape"])
            out.append(StoredPart(seq, part_id, json.loads(record), hm, meta, delivered))
        return out

    def close(self) -> None:
        """Close the file; parts still held in memory are written if the disk takes them now, else said lost."""
        left = self.retry_held()
        if left:
            self.counts["parts_lost"] += left
            log.error("%s: %d parts the disk refused (%s) are lost with this close: they were published, "
                      "not stored", self.path, left, self.problem)
        with self._lock:
            self._db.close()

    def __enter__(self) -> "PartStore":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
