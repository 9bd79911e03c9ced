"""The edge's local part store: SQLite in WAL mode; a part is written here before it is ever published."""

from __future__ import annotations

import json
import os
import secrets
import sqlite3
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import StripelineError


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
"""


@dataclass(frozen=True)
class StoredPart:
    seq: int
    part_id: str
    record: dict            # the published JSON: measurements + station, seq, t, id
    heightmap: np.ndarray | None
    hm_meta: dict | None
    delivered: float | None


class PartStore:
    """Durable, ordered part log. Thread-safe (one connection behind a lock; SQLite serialises anyway).

    `seq` is the store's monotonically increasing row id, so it survives restarts and never repeats;
    `part_id` is a globally unique id (station + uuid), so dashboards can de-duplicate across stations;
    `uid` (uuid4 hex) is the part's identity on Zenoh and `boot_id` (16 hex digits, new each time a store is
    opened, i.e. each daemon run) says which run measured it: a store that restarts at seq 1 (a new file)
    cannot make a dashboard hide its new parts.
    """

    def __init__(self, path, station: str, *, boot_id: str | None = None) -> None:
        self.path = Path(path)
        self.station = station
        self.boot_id = boot_id or secrets.token_hex(8)
        try:
            if str(path) != ":memory:":
                self.path.parent.mkdir(parents=True, exist_ok=True)
                # the store holds the plant's production record: owner-only (SQLite gives its WAL and
                # shared-memory files the database file's mode)
                os.close(os.open(self.path, os.O_RDWR | os.O_CREAT, 0o600))
            self._db = sqlite3.connect(str(path), check_same_thread=False, isolation_level=None)
            self._db.execute("PRAGMA journal_mode=WAL")
            # synchronous=FULL: a part acknowledged as stored survives a power cut, which is the point.
            self._db.execute("PRAGMA synchronous=FULL")
            self._db.executescript(SCHEMA)
            self._migrate()
        except sqlite3.Error as exc:
            raise StoreError(f"{self.path}: cannot open the part store ({exc}); check the path is writable") from None
        self._lock = threading.Lock()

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
        """Store one part; returns it with its seq and id filled in (the record that will be published)."""
        t = time.time() if t is None else float(t)
        uid = uuid.uuid4().hex
        part_id = f"{self.station}-{uid[:12]}"
        blob = None
        if heightmap is not None:
            heightmap = np.ascontiguousarray(heightmap, dtype="<f4")
            hm_meta = dict(hm_meta or {})
            hm_meta.update(shape=list(heightmap.shape), dtype=heightmap.dtype.str)
            blob = heightmap.tobytes()
        with self._lock:
            try:
                # one transaction: the row appears complete (with its own seq inside the record) or not at all
                self._db.execute("BEGIN IMMEDIATE")
                cur = self._db.execute(
                    "INSERT INTO parts (part_id, station, t, record, heightmap, hm_meta, uid, boot_id) "
                    "VALUES (?,?,?,?,?,?,?,?)", (part_id, self.station, t, "{}", blob, None, uid, self.boot_id))
                seq = cur.lastrowid
                record = dict(measurements)
                # the station's own id wins over any id from the pipeline: it must be unique across restarts
                record.update(id=part_id, station=self.station, seq=seq, t=t, uid=uid, boot_id=self.boot_id)
                if hm_meta is not None:
                    hm_meta["seq"] = seq
                    hm_meta["id"] = part_id
                self._db.execute("UPDATE parts SET record=?, hm_meta=? WHERE seq=?",
                                 (json.dumps(record), json.dumps(hm_meta) if hm_meta is not None else None, seq))
                self._db.execute("COMMIT")
            except sqlite3.Error as exc:
                if self._db.in_transaction:
                    self._db.execute("ROLLBACK")
                raise StoreError(f"{self.path}: cannot write part ({exc}); disk full?") from None
        return StoredPart(seq, part_id, record, heightmap, hm_meta, None)

    def mark_delivered(self, seq: int, t: float | None = None) -> None:
        with self._lock:
            self._db.execute("UPDATE parts SET delivered=? WHERE seq=? AND delivered IS NULL",
                             (time.time() if t is None else t, seq))

    # ---- reading -------------------------------------------------------------------------------

    def pending(self, limit: int = 1000) -> list[StoredPart]:
        """Parts stored but not yet delivered, oldest first."""
        return self._select("WHERE delivered IS NULL ORDER BY seq LIMIT ?", (limit,))

    def since(self, seq: int, limit: int = 1000, with_heightmap: bool = False) -> list[StoredPart]:
        """Parts with seq > `seq`, oldest first (the `parts?since=SEQ` history)."""
        return self._select("WHERE seq > ? ORDER BY seq LIMIT ?", (int(seq), limit), with_heightmap)

    def last(self, with_heightmap: bool = True) -> StoredPart | None:
        rows = self._select("ORDER BY seq DESC LIMIT 1", (), with_heightmap)
        return rows[0] if rows else None

    def pending_count(self) -> int:
        with self._lock:
            return self._db.execute("SELECT COUNT(*) FROM parts WHERE delivered IS NULL").fetchone()[0]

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
        with self._lock:
            self._db.close()

    def __enter__(self) -> "PartStore":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
