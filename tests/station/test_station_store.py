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
