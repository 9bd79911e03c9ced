"""Part store: durable, ordered, unique ids, pending until delivered, survives a reopen."""

import numpy as np

from stripeline.edge.store import PartStore


def test_store_orders_parts_and_keeps_them_pending_until_delivered(tmp_path):
    path = tmp_path / "parts.sqlite"
    with PartStore(path, "st1") as store:
        hm = np.arange(12, dtype=np.float32).reshape(3, 4)
        hm[0, 0] = np.nan
        a = store.add({"class": "flat", "max_height_mm": 5.0}, hm, {"pitch_mm": [0.2, 0.3]})
        b = store.add({"class": "steep", "max_height_mm": 7.0})
        assert (a.seq, b.seq) == (1, 2)
        assert a.part_id != b.part_id and a.part_id.startswith("st1-")
        assert a.record["seq"] == 1 and a.record["station"] == "st1" and a.record["id"] == a.part_id
        assert [p.seq for p in store.pending()] == [1, 2]
        store.mark_delivered(1)
        assert [p.seq for p in store.pending()] == [2]
    # reopen: WAL file on disk, nothing lost, seq continues and never repeats
    with PartStore(path, "st1") as store:
        assert store._db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        assert [p.seq for p in store.pending()] == [2]
        last = store.since(0, with_heightmap=True)[0]
        np.testing.assert_array_equal(last.heightmap, hm)
        assert last.hm_meta["pitch_mm"] == [0.2, 0.3] and last.hm_meta["seq"] == 1
        c = store.add({"class": "flat"})
        assert c.seq == 3
        assert [p.seq for p in store.since(1)] == [2, 3]
        assert store.last().seq == 3
        ids = {p.part_id for p in store.since(0)}
        assert len(ids) == 3


def test_parts_carry_a_uid_and_the_boot_id_of_the_run_that_measured_them(tmp_path):
    import re

    from stripeline.proto.payloads import PayloadError, parse_part

    path = tmp_path / "parts.sqlite"
    with PartStore(path, "st1") as store:
        a = store.add({"class": "flat", "decision": "pass"})
        b = store.add({"class": "flat", "decision": "pass"})
        boot1 = store.boot_id
    with PartStore(path, "st1") as store:
        c = store.add({"class": "flat", "decision": "pass"})
        boot2 = store.boot_id
        rows = store.since(0)
    assert re.fullmatch(r"[0-9a-f]{16}", boot1) and re.fullmatch(r"[0-9a-f]{16}", boot2) and boot1 != boot2
    uids = [p.record["uid"] for p in rows]
    assert len(set(uids)) == 3 and all(re.fullmatch(r"[0-9a-f]{32}", u) for u in uids)
    assert [p.record["boot_id"] for p in rows] == [boot1, boot1, boot2]
    assert [a.record["uid"], b.record["uid"], c.record["uid"]] == uids
    # the published record passes the part schema, which checks both fields
    import json
    parse_part(json.dumps(rows[0].record))
    for field, bad in (("uid", "A" * 32), ("uid", "0" * 31), ("boot_id", "xyz"), ("boot_id", 5)):
        try:
            parse_part(json.dumps(dict(rows[0].record, **{field: bad})))
        except PayloadError as exc:
            assert field in str(exc)
        else:
            raise AssertionError(f"{field}={bad!r} accepted")


def test_an_old_store_gains_uid_and_boot_id_for_its_rows(tmp_path):
    import json
    import re
    import sqlite3

    path = tmp_path / "old.sqlite"
    db = sqlite3.connect(path)
    db.executescript("""
        CREATE TABLE parts (seq INTEGER PRIMARY KEY AUTOINCREMENT, part_id TEXT NOT NULL UNIQUE,
            station TEXT NOT NULL, t REAL NOT NULL, record TEXT NOT NULL, heightmap BLOB, hm_meta TEXT,
            delivered REAL);""")
    for i in (1, 2):
        rec = {"id": f"st1-old{i}", "station": "st1", "seq": i, "t": 1.0, "class": "flat", "decision": "pass"}
        db.execute("INSERT INTO parts (part_id, station, t, record) VALUES (?,?,?,?)",
                   (rec["id"], "st1", 1.0, json.dumps(rec)))
    db.commit()
    db.close()
    with PartStore(path, "st1") as store:
        rows = store.since(0)
        new = store.add({"class": "flat", "decision": "pass"})
    assert [p.seq for p in rows] == [1, 2] and new.seq == 3
    assert all(re.fullmatch(r"[0-9a-f]{32}", p.record["uid"]) for p in rows)
    assert rows[0].record["uid"] != rows[1].record["uid"]
    assert all(re.fullmatch(r"[0-9a-f]{16}", p.record["boot_id"]) for p in rows)
